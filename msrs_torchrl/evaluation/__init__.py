"""Evaluation of trained policies.

* :mod:`.rollout` -- :func:`run_episodes` (one episode per start/goal pair, batched) and
  :func:`replay_states` (one episode, checked) and :func:`replay_valid_batch` (many, valid moves);
* :mod:`.pairs` -- :func:`draw_pairs`, :func:`walked_back_pairs`, :func:`displaced_module_pairs` and :func:`load_pairs_file`;
* :mod:`.statistics` -- confidence intervals and per-mode summaries;
* :mod:`.protocol` -- :func:`evaluate_policy`, the paper's test protocol next to the exact planner;
* :mod:`.report` -- :func:`format_table`, the terminal table;
* :mod:`.rows` -- :func:`measure_rows`, :func:`previous_row`, :func:`write_rows`: resumable row files of long measurements;
* :mod:`.run` -- :func:`evaluate`, what ``evaluate.py`` runs (JSON and figures);
* :mod:`.sweep` -- :func:`summarise_sweep`, a multirun's runs evaluated and grouped in one table.
"""

from msrs_torchrl.evaluation.pairs import (
    displaced_module_pairs,
    draw_pairs,
    load_pairs_file,
    walked_back_pairs,
)
from msrs_torchrl.evaluation.protocol import EVALUATION_FORMAT, OptimalLengths, evaluate_policy
from msrs_torchrl.evaluation.report import format_table
from msrs_torchrl.evaluation.rollout import (
    EpisodeResults,
    replay_states,
    replay_valid_batch,
    run_episodes,
)
from msrs_torchrl.evaluation.rows import measure_rows, previous_row, write_rows
from msrs_torchrl.evaluation.statistics import t_interval, wilson_interval

__all__ = [
    "run_episodes",
    "EpisodeResults",
    "replay_states",
    "replay_valid_batch",
    "displaced_module_pairs",
    "draw_pairs",
    "load_pairs_file",
    "walked_back_pairs",
    "evaluate_policy",
    "measure_rows",
    "previous_row",
    "write_rows",
    "OptimalLengths",
    "EVALUATION_FORMAT",
    "format_table",
    "wilson_interval",
    "t_interval",
]
