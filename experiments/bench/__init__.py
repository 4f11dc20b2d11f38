"""The benchmarks of the whole system (``comanip bench server|console|study``): the server under
clients, the console in browsers, a virtual study's CPU; each against an anchor measured in the
same run."""
