"""``survey solve``: survey identical ceiling crosses by bundle adjustment over a robot drive.

Public API: ``solve_survey`` (arrays in), ``solve_drive`` (ceilnav files in), ``SurveyOptions``,
``SurveyResult``. See docs/survey.md.
"""

from survey.solve.drive import solve_drive
from survey.solve.options import SurveyOptions
from survey.solve.result import SurveyResult
from survey.solve.solve import solve_survey

__all__ = ["solve_drive", "solve_survey", "SurveyOptions", "SurveyResult"]
