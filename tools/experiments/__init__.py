"""The paper's experiments as `cdrpr experiment NAME` (tools/cmd_experiment.py): one module
each, sharing tools/experiments/common.py (runs, process pool, metrics) and plots.py."""
