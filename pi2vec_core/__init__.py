"""pi2vec core: the π2vec method as pure numpy/torch code (no prefect, duckdb or pyarrow).

Modules: ``encoders`` (φ), ``features`` (PCA), ``successor`` (ψ and its FQE trainer),
``aggregate`` (Ψ, Actions baseline), ``baselines`` (scalar FQE), ``evaluation``
(regression, metrics, cross-validation, BEST-φ, fully-offline prediction).
"""
