"""XGBoost outlier model: a classifier (``is_nlos``) and a regressor (``pr_error_m``) trained
separately on raw-unit features (trees need no normalisation).

Native files: ``xgb_classifier.json`` and ``xgb_regressor.json`` (XGBoost's own JSON model
format). The ONNX graph is the two boosters converted by onnxmltools and merged so that one
input ``features`` feeds both outputs.
"""

from __future__ import annotations

import numpy as np

from gnss_outliers.features.lazy import lazy_module

from .base import LABEL_COLUMN, TARGET_COLUMN, OutlierModel
from .export import merge_tree_graphs

xgb = lazy_module("xgboost")
# the converter, for export only
onnx_convert = lazy_module("onnxmltools.convert")
onnx_types = lazy_module("onnxmltools.convert.common.data_types")

_ONNX_TREE_OPSET = 15  # the highest onnxmltools' XGBoost converter supports


class XGBoostModel(OutlierModel):
    """XGBoost classifier + regressor (hist trees)."""

    kind = "xgboost"
    DEFAULTS = {
        "n_estimators": 300,
        "max_depth": 6,
        "learning_rate": 0.1,
        "subsample": 0.8,
        "colsample_bytree": 1.0,
        "min_child_weight": 1.0,
        "reg_lambda": 1.0,
        "scale_pos_weight": 1.0,
        "early_stopping_rounds": 0,  # > 0: stop on the validation frame, then refit to that size
        "n_jobs": 1,
    }

    def _validate(self, params):
        for k in ("n_estimators", "max_depth", "n_jobs"):
            if params[k] < 1:
                raise ValueError(f"model '{self.kind}': parameter '{k}' must be >= 1")
        if not 0 < params["learning_rate"] <= 1:
            raise ValueError(f"model '{self.kind}': parameter 'learning_rate' must be in (0, 1]")

    def _xgb_kwargs(self, n_estimators):
        p = self.params
        return dict(n_estimators=n_estimators, max_depth=p["max_depth"],
                    learning_rate=p["learning_rate"], subsample=p["subsample"],
                    colsample_bytree=p["colsample_bytree"], min_child_weight=p["min_child_weight"],
                    reg_lambda=p["reg_lambda"], tree_method="hist", n_jobs=p["n_jobs"],
                    random_state=p["seed"])

    def _fit(self, train, val):
        names = list(self.feature_names_)
        x = train.loc[:, names].to_numpy(np.float32)
        y = train[LABEL_COLUMN].to_numpy(bool).astype(np.int32)
        e = train[TARGET_COLUMN].to_numpy(np.float32)
        if len(np.unique(y)) < 2:
            raise ValueError(f"model '{self.kind}': training data holds only one class")
        n_clf = n_reg = self.params["n_estimators"]
        es = self.params["early_stopping_rounds"]
        if es > 0 and val is not None and len(val):
            xv = val.loc[:, names].to_numpy(np.float32)
            c = xgb.XGBClassifier(**self._xgb_kwargs(n_clf), early_stopping_rounds=es,
                                  scale_pos_weight=self.params["scale_pos_weight"],
                                  objective="binary:logistic")
            c.fit(x, y, eval_set=[(xv, val[LABEL_COLUMN].to_numpy(bool).astype(np.int32))],
                  verbose=False)
            r = xgb.XGBRegressor(**self._xgb_kwargs(n_reg), early_stopping_rounds=es)
            r.fit(x, e, eval_set=[(xv, val[TARGET_COLUMN].to_numpy(np.float32))], verbose=False)
            n_clf, n_reg = c.best_iteration + 1, r.best_iteration + 1
        self.clf_ = xgb.XGBClassifier(**self._xgb_kwargs(n_clf), objective="binary:logistic",
                                      scale_pos_weight=self.params["scale_pos_weight"]).fit(x, y)
        self.reg_ = xgb.XGBRegressor(**self._xgb_kwargs(n_reg)).fit(x, e)

    def _predict_arrays(self, arrays):
        x = arrays["features"]
        return self.clf_.predict_proba(x)[:, 1], self.reg_.predict(x)

    def native_state(self):
        return ({"n_estimators_classifier": int(self.clf_.get_booster().num_boosted_rounds()),
                 "n_estimators_regressor": int(self.reg_.get_booster().num_boosted_rounds())},
                {"xgb_classifier.json": bytes(self.clf_.get_booster().save_raw("json")),
                 "xgb_regressor.json": bytes(self.reg_.get_booster().save_raw("json"))})

    def restore_native(self, state, files):
        self.clf_ = xgb.XGBClassifier()
        self.clf_.load_model(bytearray(files["xgb_classifier.json"]))
        self.reg_ = xgb.XGBRegressor()
        self.reg_.load_model(bytearray(files["xgb_regressor.json"]))

    def onnx_model(self):
        n = len(self.feature_names_)
        types = [("features", onnx_types.FloatTensorType([None, n]))]
        c = onnx_convert.convert_xgboost(self.clf_, initial_types=types,
                                         target_opset=_ONNX_TREE_OPSET)
        r = onnx_convert.convert_xgboost(self.reg_, initial_types=types,
                                         target_opset=_ONNX_TREE_OPSET)
        return merge_tree_graphs(c, c.graph.output[1].name, r, r.graph.output[0].name, n)
