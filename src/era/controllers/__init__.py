"""Controllers behind one contract (``base``), found by name (``registry``): VPF, MPC, ERA, MLP policies,
the privileged oracle and the fail-safe wrapper."""
