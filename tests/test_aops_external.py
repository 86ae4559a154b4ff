"""The published AOPS cartpole arrays through the public evaluation API.

Reference figures (the data's README beside the published archive, computed independently):
Actions NMAE 0.11, Spearman 0.64, regret@1 0.18; FQE Spearman 0.67, regret@1 0.16.
Ours must land within ±0.03 with the same protocol (3-fold CV, 20 random repeats).
"""

from pathlib import Path

import numpy as np
import pytest

from pi2vec_core.aggregate import actions_representation
from pi2vec_core.evaluation import cross_validate, score_predictions

ARCHIVE = Path(__file__).resolve().parents[1] / "data" / "aops_cartpole.npz"  # shipped in the repository


@pytest.fixture(scope="module")
def aops():
    if not ARCHIVE.exists():
        pytest.fail(f"{ARCHIVE} is missing: the AOPS data ships in the repository's data/ (data/README.md)")
    data = np.load(ARCHIVE)
    return {
        "actions": actions_representation(data["actions"]).astype(np.float64),
        "values": data["return_samples"].mean(axis=1).astype(np.float64),
        "fqe": data["fqe"].astype(np.float64),
    }


def test_actions_representation_matches_independent_figures(aops):
    assert aops["actions"].shape == (76, 1000)
    result = cross_validate(aops["actions"], aops["values"], folds=3, repeats=20, seed=0)
    assert result.summary["nmae"].mean == pytest.approx(0.11, abs=0.03)
    assert result.summary["spearman"].mean == pytest.approx(0.64, abs=0.03)
    assert result.summary["regret_at_1"].mean == pytest.approx(0.18, abs=0.03)


def test_fqe_as_predictions_matches_independent_figures(aops):
    result = score_predictions(aops["fqe"], aops["values"], folds=3, repeats=20, seed=0)
    assert result.summary["spearman"].mean == pytest.approx(0.67, abs=0.03)
    assert result.summary["regret_at_1"].mean == pytest.approx(0.16, abs=0.03)
