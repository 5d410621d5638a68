"""Where the graph's functions are evaluated: the looped shooting family compiled to C or
run on the CasADi VM, the disk cache of compiled libraries, the Newton kernels compiled
with a family, IPOPT problems on the compiled path, and the in-process function caches."""
