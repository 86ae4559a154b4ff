"""Cross-validated rows are kept by content: an unchanged row is read back, a changed one recomputed."""

import numpy as np
from pi2vec_core import study
from pi2vec_core.study import ACTIONS, JOINED, StudyConfig, answer_pool, run_study
from pi2vec_core.uncertainty import Evidence
from storage.study_rows import StoredStudyRows


def setting(seed: int = 0, policies: int = 14):
    rng = np.random.default_rng(seed)
    actions, psi = rng.normal(size=(policies, 6)), rng.normal(size=(policies, 4))
    values = psi[:, 0] * 3 + actions[:, 1] + rng.normal(size=policies) * 0.1
    return values, actions, psi


def study_of(values, actions, psi, measured, memo, config=StudyConfig(folds=3, repeats=2)):
    fitted = {ACTIONS: actions[measured], "π2vec a": psi[measured], "π2vec b": -psi[measured]}
    new = {ACTIONS: actions[~measured], "π2vec a": psi[~measured], "π2vec b": -psi[~measured]}
    fitted, new, candidates = answer_pool(fitted, new, ("π2vec a", "π2vec b"), config.answer)
    evidence = Evidence(np.ones(measured.sum(), int), values[measured])
    return run_study(values[measured], fitted, ("π2vec a", "π2vec b"), {}, config, candidates, evidence, memo)


def test_unchanged_rows_are_read_back_and_equal_a_fresh_study(tmp_path, monkeypatch):
    values, actions, psi = setting()
    measured = np.arange(14) < 12
    rows = StoredStudyRows(tmp_path, "code-v1")
    first = study_of(values, actions, psi, measured, rows)
    assert len(rows) == len(first) and rows.hits == 0
    again = study_of(values, actions, psi, measured, StoredStudyRows(tmp_path, "code-v1"))
    for name, result in first.items():
        np.testing.assert_array_equal(again[name].predictions, result.predictions)
        assert again[name].summary == result.summary and again[name].chosen == result.chosen

    # One more unmeasured policy: the plain rows and BEST-φ are read back; the ⊕ rows and the answer,
    # standardised over every policy, change and are cross-validated again.
    calls = []
    real = study.cross_validate
    monkeypatch.setattr(study, "cross_validate", lambda *a, **k: calls.append(1) or real(*a, **k))
    reread = StoredStudyRows(tmp_path, "code-v1")
    grown = [np.r_[array, array[:1] * 5] for array in (values, actions, psi)]
    added = study_of(*grown, np.r_[measured, False], reread)
    assert reread.hits == 4  # Actions, π2vec a, π2vec b, BEST-φ
    assert len(calls) == 2  # π2vec a ⊕ Actions, π2vec b ⊕ Actions
    assert added[ACTIONS].summary == first[ACTIONS].summary
    assert added["π2vec a" + JOINED].summary != first["π2vec a" + JOINED].summary


def test_a_change_of_returns_settings_or_code_misses_and_a_bad_file_is_a_miss(tmp_path):
    values, actions, psi = setting()
    measured = np.arange(14) < 12
    rows = StoredStudyRows(tmp_path, "code-v1")
    study_of(values, actions, psi, measured, rows)
    stored = len(rows)
    for changed in (StoredStudyRows(tmp_path, "code-v2"), rows):
        study_of(values + (changed is rows), actions, psi, measured, changed)
        assert changed.hits == 0
    study_of(values, actions, psi, measured, rows, StudyConfig(folds=3, repeats=3))
    assert rows.hits == 0 and len(rows) == 3 * stored
    for path in rows.directory.glob("*.json"):
        path.write_text("{truncated")
    fresh = StoredStudyRows(tmp_path, "code-v1")
    result = study_of(values, actions, psi, measured, fresh)
    assert fresh.hits == 0 and result[ACTIONS].summary["nmae"].folds == 6
    rewritten = StoredStudyRows(tmp_path, "code-v1")
    study_of(values, actions, psi, measured, rewritten)
    assert rewritten.hits == len(result)  # the bad files were replaced by readable ones
