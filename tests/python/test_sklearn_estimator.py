"""taskseq.GaussianMixture as a scikit-learn estimator (#21): check_estimator, clone, Pipeline,
GridSearchCV, cross_val_score, check_is_fitted, NotFittedError, ConvergenceWarning, warm_start,
feature names and scikit-learn's input validation; and taskseq without scikit-learn."""

import pickle
import subprocess
import sys
import warnings

import numpy as np
import pandas as pd
import pytest
import scipy.sparse
from sklearn.base import clone
from sklearn.exceptions import ConvergenceWarning, NotFittedError
from sklearn.mixture import GaussianMixture as SkGaussianMixture
from sklearn.model_selection import GridSearchCV, cross_val_score
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler
from sklearn.utils.estimator_checks import check_estimator
from sklearn.utils.validation import check_is_fitted

import taskseq


def blobs(n=300, seed=0):
    rng = np.random.default_rng(seed)
    return np.concatenate([rng.normal(-2, 0.5, (n // 2, 2)), rng.normal(2, 0.7, (n - n // 2, 2))])


def failed(estimator):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        results = check_estimator(estimator, on_fail=None)
    return {r["check_name"] for r in results if r["status"] == "failed"}, len(results)


def test_check_estimator_fails_nothing_scikit_learns_own_mixture_passes():
    ours, n_ours = failed(taskseq.GaussianMixture())
    theirs, n_theirs = failed(SkGaussianMixture())
    assert n_ours == n_theirs and n_ours >= 40
    assert ours <= theirs, f"taskseq fails {sorted(ours - theirs)}"


def test_clone_pipeline_grid_search_and_cross_validation():
    X = blobs()
    gm = taskseq.GaussianMixture(2, random_state=0)
    c = clone(gm)
    assert c.get_params() == gm.get_params() and not hasattr(c, "means_")
    pipe = make_pipeline(StandardScaler(), taskseq.GaussianMixture(2, random_state=0)).fit(X)
    assert np.isfinite(pipe.score(X))
    search = GridSearchCV(taskseq.GaussianMixture(random_state=0), {"n_components": [1, 2, 3]}, cv=3).fit(X)
    assert search.best_params_["n_components"] >= 2
    scores = cross_val_score(taskseq.GaussianMixture(2, random_state=0), X, cv=3)
    assert scores.shape == (3,) and np.all(np.isfinite(scores))
    with pytest.raises(NotFittedError):
        check_is_fitted(taskseq.GaussianMixture())
    check_is_fitted(taskseq.GaussianMixture(2, random_state=0).fit(X))


def test_unfitted_non_converged_warm_start_and_feature_names():
    X = blobs()
    with pytest.raises(NotFittedError, match="not fitted yet"):
        taskseq.GaussianMixture().predict(X)
    with pytest.warns(ConvergenceWarning, match="did not converge"):
        taskseq.GaussianMixture(2, max_iter=1, random_state=0).fit(X)
    gm = taskseq.GaussianMixture(2, random_state=0, warm_start=True, tol=1e-10, max_iter=5)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        gm.fit(X)
        first = gm.lower_bound_
        gm.fit(X)  # continues from the previous parameters: the bound keeps rising
    assert gm.lower_bound_ >= first - 1e-12
    assert gm.lower_bounds_[0] >= first - 1e-9
    df = pd.DataFrame(X, columns=["a", "b"])
    fitted = taskseq.GaussianMixture(2, random_state=0).fit(df)
    assert list(fitted.feature_names_in_) == ["a", "b"] and fitted.n_features_in_ == 2
    with pytest.raises(ValueError, match="X has 3 features, but GaussianMixture is expecting 2 features"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "X does not have valid feature names"
            fitted.score_samples(np.zeros((4, 3)))
    assert pickle.loads(pickle.dumps(fitted)).score(df) == fitted.score(df)


def test_verbose_reports_the_fit(capsys):
    taskseq.GaussianMixture(2, random_state=0, verbose=2, verbose_interval=1).fit(blobs())
    out = capsys.readouterr().out
    assert "Iteration 1\t lower bound" in out and "Initialization converged. iterations:" in out


@pytest.mark.parametrize("bad, error, pattern", [
    (blobs().astype(complex), ValueError, "Complex data not supported"),
    (scipy.sparse.csr_matrix(blobs()), TypeError, "Sparse data was passed"),
    (np.array([[0.0, np.nan], [1.0, 2.0], [2.0, 1.0]]), ValueError, "Input X contains NaN"),
    (np.array([[0.0, np.inf], [1.0, 2.0], [2.0, 1.0]]), ValueError, "Input X contains infinity"),
    (np.arange(5.0), ValueError, "Expected 2D array, got 1D array"),
    (np.zeros((1, 2)), ValueError, "minimum of 2 is required"),
    (np.zeros((0, 2)), ValueError, "minimum of 2 is required"),
])
def test_input_validation_is_scikit_learns(bad, error, pattern):
    for model in (taskseq.GaussianMixture(1), SkGaussianMixture(1)):
        with pytest.raises(error, match=pattern):
            model.fit(bad)


def test_taskseq_imports_and_fits_without_scikit_learn():
    code = """
import sys
sys.modules["sklearn"] = None  # any import of scikit-learn now fails
import numpy as np
import taskseq
assert not taskseq._HAVE_SKLEARN
gm = taskseq.GaussianMixture(2, random_state=0).fit(np.random.default_rng(0).normal(size=(50, 2)))
assert gm.n_features_in_ == 2 and gm.converged_
try:
    taskseq.GaussianMixture().predict(np.zeros((3, 2)))
except taskseq.NotFittedError as e:
    assert isinstance(e, ValueError) and isinstance(e, AttributeError)
else:
    raise AssertionError("no NotFittedError")
print("ok", repr(gm))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.startswith("ok GaussianMixture(n_components=2")
