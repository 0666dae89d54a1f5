"""The paper's protocol: the 100 fixed tasks, metrics, evaluation files, reports (Table I, Fig. 2),
renders and the experiment grid.
May import: sim, learning, runtime (run logs, process shells), config, errors, atomic."""
