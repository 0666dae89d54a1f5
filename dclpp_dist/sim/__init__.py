"""The simulated world and what the robot perceives: geometry (eqs. 1, 3, 4, 6), observations
(E3, B0, B0-Prec, F1, G2), reward, the IR-SIM env (the only importer of irsim), the PID expert.
May import: config, errors. Never learning, runtime, evaluation, deploy or transport."""
