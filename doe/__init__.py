"""Many scenes: studies, designs, runners, datasets, analysis and reports."""

from doe.dataset import load, run_table
from doe.runner import FunctionModel, run_study
from doe.study import Study, StudyError, load_study

__all__ = ["FunctionModel", "Study", "StudyError", "load", "load_study", "run_study", "run_table"]
