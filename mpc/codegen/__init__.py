"""C code export of the MPC and plant (CasADi code generation plus a C step API) and its ctypes binding."""
