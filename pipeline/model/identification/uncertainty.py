"""Uncertainty of identified parameters: the spread of repetitions and a local covariance."""

from __future__ import annotations

from typing import Any, Callable, Sequence

import numpy as np


def spread(samples: np.ndarray, names: Sequence[str], /) -> dict[str, Any]:
    """Mean, standard deviation, percentiles and correlation matrix of estimates.

    Parameters
    ----------
    samples : ndarray, shape (n, d)
        One row of parameter estimates per repetition.
    names : sequence of str
        Parameter names (length d).

    Returns
    -------
    dict
        ``n``, per name ``{mean, std, cv, p05, p50, p95, min, max}``, and ``correlation``
        (Pearson, d x d nested lists; NaN where a parameter did not vary).
    """
    s = np.atleast_2d(np.asarray(samples, dtype=float))
    out: dict[str, Any] = {"n": int(s.shape[0]), "names": list(names), "parameters": {}}
    for j, name in enumerate(names):
        col = s[:, j]
        mean = float(np.mean(col))
        std = float(np.std(col, ddof=1)) if len(col) > 1 else float("nan")
        out["parameters"][name] = {
            "mean": mean, "std": std, "cv": std / abs(mean) if mean else float("nan"),
            "p05": float(np.percentile(col, 5)), "p50": float(np.median(col)),
            "p95": float(np.percentile(col, 95)), "min": float(col.min()),
            "max": float(col.max())}
    if s.shape[0] > 2:
        with np.errstate(invalid="ignore", divide="ignore"):
            corr = np.corrcoef(s, rowvar=False)
    else:
        corr = np.full((s.shape[1], s.shape[1]), np.nan)
    out["correlation"] = np.atleast_2d(corr).tolist()
    return out


def local_curvature(cost: Callable[[np.ndarray], float], x: np.ndarray, /, *,
                    rel_step: float = 1e-3, n_samples: int,
                    residual_dof: int | None = None) -> dict[str, Any]:
    """Gauss-Newton style covariance from the finite-difference Hessian of the RSS.

    ``cov = 2 s^2 H^-1`` with ``s^2 = RSS / (n - d)``: the usual least-squares
    approximation. Reported as a second, local opinion next to the repetition spread.

    Returns
    -------
    dict
        ``std`` (per coordinate), ``correlation`` (d x d), ``hessian``; NaN entries if the
        Hessian is not positive definite (a flat or kinked valley).
    """
    x = np.asarray(x, dtype=float)
    d = len(x)
    h = rel_step * np.maximum(np.abs(x), 1e-3)
    f0 = cost(x)
    H = np.empty((d, d))
    for i in range(d):
        for j in range(i, d):
            ei, ej = np.eye(d)[i] * h[i], np.eye(d)[j] * h[j]
            if i == j:
                H[i, i] = (cost(x + ei) - 2 * f0 + cost(x - ei)) / h[i] ** 2
            else:
                H[i, j] = H[j, i] = (cost(x + ei + ej) - cost(x + ei - ej) - cost(x - ei + ej)
                                     + cost(x - ei - ej)) / (4 * h[i] * h[j])
    dof = residual_dof if residual_dof is not None else n_samples - d
    s2 = f0 / max(dof, 1)
    try:
        np.linalg.cholesky(H)
        cov = 2.0 * s2 * np.linalg.inv(H)
        std = np.sqrt(np.diag(cov))
        corr = cov / np.outer(std, std)
    except np.linalg.LinAlgError:
        std = np.full(d, np.nan)
        corr = np.full((d, d), np.nan)
    return {"std": std.tolist(), "correlation": corr.tolist(), "hessian": H.tolist(),
            "residual_variance": float(s2)}
