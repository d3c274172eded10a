"""Evaluation of trained policies: evaluators, statistics over seeds, Markdown tables, exploitability,
evaluate.py's reports and their files, plots, videos and sim-to-sim in MuJoCo C."""
