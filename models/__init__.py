"""Outlier predictors behind one interface (SVM, XGBoost, LSTM, TE-LSTM, threshold
baselines), their training loops, metrics, permutation importance and export."""
