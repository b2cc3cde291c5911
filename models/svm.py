"""SVM outlier models: an RBF kernel approximated by Nystroem features plus linear models.

Classification: standardise (training mean/std) -> Nystroem RBF map (``n_components``
landmarks, ``gamma``) -> linear SVM (SGD, hinge loss) -> Platt scaling (a 1-D logistic fit of
``p_nlos`` on the decision value). Regression, trained separately as the paper does: the same
map -> linear epsilon-insensitive SVR (SGD) on the standardised ``pr_error_m``.

``svm`` trains on every training row; with an LOS-heavy set it rarely predicts NLOS (the
paper's SVM row: NLOS recall 0.01). ``svm_balanced`` (the paper's SVM*) trains on a
class-balanced subset: all rows of the minority class and as many, drawn at random with
``seed``, of the majority class.

After fitting, prediction runs on the extracted arrays in numpy (float64), which is also
exactly what the ONNX graph computes.
"""

from __future__ import annotations

import warnings

import numpy as np
from onnx import TensorProto

from gnss_outliers.features.lazy import lazy_module

from .base import LABEL_COLUMN, TARGET_COLUMN, OutlierModel
from .export import GraphBuilder, npy_bytes, npy_load, table_io

# scikit-learn fits the model; a loaded one predicts with numpy alone
kernel_approximation = lazy_module("sklearn.kernel_approximation")
linear_model = lazy_module("sklearn.linear_model")
sk_exceptions = lazy_module("sklearn.exceptions")

_ARRAYS = ("mean", "std", "components", "normalization", "coef", "reg_coef")


class SVMModel(OutlierModel):
    """Nystroem-RBF linear SVM classifier + SVR regressor (see module docstring)."""

    kind = "svm"
    DEFAULTS = {
        "n_components": 300,
        "gamma": 0.2,  # RBF width on standardised features
        "alpha": 1e-4,  # SGD L2 regularisation
        "max_iter": 100,
        "epsilon": 0.1,  # SVR tube, in standard deviations of pr_error_m
        "max_train_rows": 200_000,
        "balanced": False,
    }

    def _validate(self, params):
        for k in ("n_components", "max_iter", "max_train_rows"):
            if params[k] < 1:
                raise ValueError(f"model '{self.kind}': parameter '{k}' must be >= 1")
        for k in ("gamma", "alpha"):
            if params[k] <= 0:
                raise ValueError(f"model '{self.kind}': parameter '{k}' must be > 0")

    def _training_rows(self, train, rng):
        y = train[LABEL_COLUMN].to_numpy(bool)
        idx = np.arange(len(train))
        if self.params["balanced"]:
            pos, neg = idx[y], idx[~y]
            small, big = (pos, neg) if len(pos) <= len(neg) else (neg, pos)
            if len(small) == 0:
                raise ValueError(f"model '{self.kind}': training data holds only one class")
            idx = np.sort(np.concatenate([small, rng.choice(big, len(small), replace=False)]))
        if len(idx) > self.params["max_train_rows"]:
            idx = np.sort(rng.choice(idx, self.params["max_train_rows"], replace=False))
        return idx

    def _fit(self, train, val):
        Nystroem = kernel_approximation.Nystroem
        ConvergenceWarning = sk_exceptions.ConvergenceWarning
        LogisticRegression, SGDClassifier, SGDRegressor = (
            linear_model.LogisticRegression, linear_model.SGDClassifier,
            linear_model.SGDRegressor)

        with warnings.catch_warnings():
            # SGD stops at max_iter on large sets; the fit is still usable
            warnings.simplefilter("ignore", ConvergenceWarning)
            self._fit_arrays(train, LogisticRegression, SGDClassifier, SGDRegressor, Nystroem)

    def _fit_arrays(self, train, LogisticRegression, SGDClassifier, SGDRegressor, Nystroem):

        p = self.params
        rng = np.random.default_rng(p["seed"])
        idx = self._training_rows(train, rng)
        x = train.loc[:, list(self.feature_names_)].to_numpy(np.float32).astype(np.float64)
        y = train[LABEL_COLUMN].to_numpy(bool)
        e = train[TARGET_COLUMN].to_numpy(np.float64)
        self.mean_ = x.mean(axis=0)
        self.std_ = np.where(x.std(axis=0) > 1e-12, x.std(axis=0), 1.0)
        z = (x[idx] - self.mean_) / self.std_
        ny = Nystroem(kernel="rbf", gamma=p["gamma"], n_components=min(p["n_components"], len(idx)),
                      random_state=p["seed"]).fit(z)
        self.components_ = ny.components_.astype(np.float64)
        self.normalization_ = ny.normalization_.astype(np.float64)
        phi = self._phi(z)
        if len(np.unique(y[idx])) < 2:
            raise ValueError(f"model '{self.kind}': training data holds only one class")
        clf = SGDClassifier(loss="hinge", alpha=p["alpha"], max_iter=p["max_iter"], tol=1e-4,
                            random_state=p["seed"]).fit(phi, y[idx])
        self.coef_ = clf.coef_.ravel().astype(np.float64)
        self.intercept_ = float(clf.intercept_[0])
        dec = phi @ self.coef_ + self.intercept_
        platt = LogisticRegression(C=1e4).fit(dec[:, None], y[idx])
        self.platt_a_, self.platt_b_ = float(platt.coef_[0, 0]), float(platt.intercept_[0])
        self.err_mean_ = float(e.mean())
        self.err_std_ = float(e.std()) if e.std() > 1e-12 else 1.0
        reg = SGDRegressor(loss="epsilon_insensitive", epsilon=p["epsilon"], alpha=p["alpha"],
                           max_iter=p["max_iter"], tol=1e-4, random_state=p["seed"])
        reg.fit(phi, (e[idx] - self.err_mean_) / self.err_std_)
        self.reg_coef_ = reg.coef_.ravel().astype(np.float64)
        self.reg_intercept_ = float(reg.intercept_[0])

    def _phi(self, z):
        c = self.components_
        d2 = (z ** 2).sum(1)[:, None] - 2.0 * z @ c.T + (c ** 2).sum(1)[None, :]
        k = np.exp(-self.params["gamma"] * np.maximum(d2, 0.0))
        return k @ self.normalization_.T

    def _predict_arrays(self, arrays):
        z = (arrays["features"].astype(np.float64) - self.mean_) / self.std_
        phi = self._phi(z)
        dec = phi @ self.coef_ + self.intercept_
        p = 1.0 / (1.0 + np.exp(-(self.platt_a_ * dec + self.platt_b_)))
        e = (phi @ self.reg_coef_ + self.reg_intercept_) * self.err_std_ + self.err_mean_
        return p, e

    def normalisation(self):
        return {"method": "standardise", "fitted_on": "training rows", "applied_in": "onnx_graph",
                "mean": self.mean_.tolist(), "std": self.std_.tolist()}

    def native_state(self):
        scal = {"intercept": self.intercept_, "platt_a": self.platt_a_, "platt_b": self.platt_b_,
                "err_mean": self.err_mean_, "err_std": self.err_std_,
                "reg_intercept": self.reg_intercept_}
        files = {f"{k}.npy": npy_bytes(getattr(self, f"{k}_")) for k in _ARRAYS}
        return scal, files

    def restore_native(self, state, files):
        for k in _ARRAYS:
            setattr(self, f"{k}_", npy_load(files[f"{k}.npy"]).astype(np.float64))
        self.intercept_ = float(state["intercept"])
        self.platt_a_, self.platt_b_ = float(state["platt_a"]), float(state["platt_b"])
        self.err_mean_, self.err_std_ = float(state["err_mean"]), float(state["err_std"])
        self.reg_intercept_ = float(state["reg_intercept"])

    def onnx_model(self):
        b = GraphBuilder(self.kind)
        x = b.op("Cast", "features", to=TensorProto.DOUBLE)
        z = b.op("Div", b.op("Sub", x, b.const(self.mean_)), b.const(self.std_))
        c = self.components_
        zz = b.op("ReduceSum", b.op("Mul", z, z), b.const([1], np.int64), keepdims=1)
        zc = b.op("MatMul", z, b.const(c.T.copy()))
        d2 = b.op("Add", b.op("Sub", zz, b.op("Mul", zc, b.const(2.0))),
                  b.const((c ** 2).sum(1)[None, :]))
        d2 = b.op("Max", d2, b.const(0.0))
        k = b.op("Exp", b.op("Mul", d2, b.const(-self.params["gamma"])))
        phi = b.op("MatMul", k, b.const(self.normalization_.T.copy()))
        dec = b.op("Add", b.op("MatMul", phi, b.const(self.coef_)), b.const(self.intercept_))
        logit = b.op("Add", b.op("Mul", dec, b.const(self.platt_a_)), b.const(self.platt_b_))
        b.op("Cast", b.op("Sigmoid", logit), to=TensorProto.FLOAT, out="p_nlos")
        r = b.op("Add", b.op("MatMul", phi, b.const(self.reg_coef_)),
                 b.const(self.reg_intercept_))
        r = b.op("Add", b.op("Mul", r, b.const(self.err_std_)), b.const(self.err_mean_))
        b.op("Cast", r, to=TensorProto.FLOAT, out="pr_error_pred_m")
        return b.model(*table_io(len(self.feature_names_)))


class BalancedSVMModel(SVMModel):
    """SVM* of the paper: trained on a class-balanced subset of the training rows."""

    kind = "svm_balanced"
    DEFAULTS = {**SVMModel.DEFAULTS, "balanced": True}
