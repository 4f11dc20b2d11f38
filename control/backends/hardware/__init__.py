"""The lab's real devices behind the backend contract: ATI Net F/T boxes, motion capture
(OptiTrack NatNet), and Baxter and the mecanum base through rosbridge."""
