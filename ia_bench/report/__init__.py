"""The report: MLflow runs -> the paper's tables and figures, with statistics over seeds.

``python -m ia_bench.report`` reads the runs (:mod:`.runs`), fills the table definitions
(:mod:`.tables`) with per-seed statistics (:mod:`.stats`) beside the paper's numbers
(:mod:`.published`), writes CSV, Markdown and LaTeX (:mod:`.render`), the figures
(:mod:`.figures`) and report.pdf (:mod:`.pdf`).
"""
