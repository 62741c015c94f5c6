"""Evaluation as a library: the episodes of an evaluation and their seeds (:mod:`.jobs`), one
episode and the process / Ray runners (:mod:`.runner`), method specs (:mod:`.specs`), summaries
(:mod:`.summary`), the output folder (:mod:`.results`), figures (:mod:`.figures`) and a whole run
(:mod:`.run`). The command line (:mod:`lags_rl.evaluate`), the training monitor and the
benchmarks use it; ``docs/evaluation.md`` shows it from Python."""

from .figures import log_to_tensorboard, write_figures, write_team_figures
from .jobs import (
    Cell,
    EvaluationError,
    Job,
    episode_starts,
    job_key,
    make_jobs,
    method_rng,
    row_key,
    stable_id,
    team_episode_starts,
)
from .results import FIGURE_DATA, OUTPUTS, SETTINGS_FILE, EpisodeWriter, figure_record, prepare_out
from .run import run_evaluation
from .runner import run_episode, run_jobs
from .specs import (
    MethodSpecs,
    complete_specs,
    deprecation_lines,
    option_types,
    parse_checkpoints,
    parse_method_spec,
    parse_method_specs,
)
from .summary import (
    BY_ROBOTS_FIELDS,
    SUMMARY_FIELDS,
    TEAM_SUMMARY_FIELDS,
    add_sizes,
    as_team_rows,
    csv_text,
    markdown_table,
    ratio_of_sums,
    size_of,
    summarise,
    summarise_pooled,
    summarise_team,
)

__all__ = [
    "BY_ROBOTS_FIELDS", "FIGURE_DATA", "OUTPUTS", "SETTINGS_FILE", "SUMMARY_FIELDS", "TEAM_SUMMARY_FIELDS", "Cell", "EpisodeWriter",
    "EvaluationError", "Job", "MethodSpecs", "add_sizes", "as_team_rows", "complete_specs", "csv_text", "deprecation_lines",
    "episode_starts", "option_types",
    "figure_record", "job_key", "log_to_tensorboard", "make_jobs", "markdown_table", "method_rng",
    "parse_checkpoints", "parse_method_spec", "parse_method_specs", "prepare_out", "ratio_of_sums", "row_key",
    "run_episode", "run_evaluation", "run_jobs", "size_of", "stable_id", "summarise", "summarise_pooled", "summarise_team",
    "team_episode_starts", "write_figures", "write_team_figures",
]
