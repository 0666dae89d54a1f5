"""What learns: networks (eqs. 5, 7-9), the SAC learner, replay, the acting policy, checkpoints
and the optimiser-health diagnostics; torch lives here.
May import: config, errors, atomic. Never sim, runtime, evaluation, deploy or transport."""
