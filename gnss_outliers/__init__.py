"""gnss-outliers: learned GNSS outlier prediction and robust factor-graph localization.

Sub-packages (one per room): ``features`` (data layer), ``estimation`` (GTSAM graphs),
``models`` (outlier predictors), ``pipelines`` (stages, CLI, tracking).
"""

__version__ = "0.1.0"
