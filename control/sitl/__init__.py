"""The software-in-the-loop lab: the pybullet lab behind Net F/T RDT, NatNet and rosbridge."""
