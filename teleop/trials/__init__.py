"""Trials with people: a trial file lists conditions (delay profile × scheme × course), the
operator source and the participants; each participant drives every condition once, in an order
counterbalanced across participants, a networked run each, a row each in a pyarrow table.

spec.py (the trial file, every condition resolved before any run), order.py (the balanced Latin
square), runner.py (one participant's conditions, resumable), ready.py (the ready screen before
each condition of a person's trial: a page in the participant's browser, page/, and the
experimenter's terminal), table.py (the only pyarrow user: trials.parquet), summary.py (the figure
and the summary per condition). The command and its runs as launches: teleop/apps/trial.py.
"""
