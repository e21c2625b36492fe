"""Control: Algorithm 1 as a Drake system, servo models, tasks, closed-loop runs, sweeps."""
