"""The online controller: the Python reference of each method, the control laws (18)/(37) and the compiled step binding; imports nothing of the simulated plant."""
