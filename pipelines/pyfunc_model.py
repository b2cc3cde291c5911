"""The MLflow ``pyfunc`` model around an exported artifact (MLflow's "models from code").

MLflow copies this file into every logged model and runs it when the model is loaded, so a
registered model needs no pickle: ``mlflow.pyfunc.load_model("models:/NAME@champion")``
verifies the artifact's checksums (:class:`ArtifactPredictor` refuses a tampered file) and
predicts with onnxruntime. Input: a FEATURES-like table (``time_gps_s``, ``sv_id`` and the
artifact's feature columns, raw units); output: ``p_nlos``, ``pr_error_pred_m`` and
``is_nlos_pred`` (the decision at the model's own tuned threshold), one row per input row.
"""

from __future__ import annotations

import mlflow
import pandas as pd
from mlflow.pyfunc import PythonModel

from gnss_outliers.estimation.predictor import ArtifactPredictor
from gnss_outliers.pipelines.model_registry import ARTIFACT_KEY


class OutlierArtifactModel(PythonModel):
    def load_context(self, context) -> None:
        self.predictor = ArtifactPredictor(context.artifacts[ARTIFACT_KEY])

    def predict(self, context, model_input: pd.DataFrame, params=None) -> pd.DataFrame:
        p, e = self.predictor.predict(model_input)
        return pd.DataFrame({"p_nlos": p, "pr_error_pred_m": e,
                             "is_nlos_pred": p >= self.predictor.threshold},
                            index=model_input.index)


mlflow.models.set_model(OutlierArtifactModel())
