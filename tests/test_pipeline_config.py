"""The pipeline config: the shipped files parse; bad keys, types and values are named."""

from pathlib import Path

import pytest

from flows.config import load_config, parse_config

ROOT = Path(__file__).resolve().parents[1]


def test_shipped_configs_parse():
    quick = load_config(ROOT / "configs" / "quickstart.toml")
    assert quick.zoo.size == 12 and quick.zoo.task == "assembly-v3"
    assert [e.name for e in quick.encoders] == ["state", "random"]
    assert (quick.successor.method, quick.successor.head, quick.successor.lstd_ridge) == ("lstd", "mean", 100.0)
    tiny = load_config(ROOT / "tests" / "configs" / "tiny.toml")
    assert tiny.zoo.size == 5 and tiny.evaluation.folds == 2


@pytest.mark.parametrize(
    "values, message",
    [
        ({"dataset": {"episodes": 3}}, r"unknown key\(s\) dataset\.episodes"),
        ({"datasets": {}}, r"unknown section\(s\) \['datasets'\]"),
        ({"dataset": {"horizon": "long"}}, "dataset.horizon must be int, got str"),
        ({"dataset": {"episodes_per_task": -2}}, "episodes_per_task=-2"),
        ({"ground_truth": {"episodes": 0}}, "ground_truth.episodes=0"),
        ({"evaluation": {"folds": 40}}, "evaluation.folds=40 exceeds the zoo's 12 measured policies"),
        ({"encoders": [{"name": "dino"}]}, "unknown encoder 'dino'"),
        ({"encoders": [{"model": "resnet18"}]}, r"encoders\[0\] needs a name"),
        ({"successor": {"preset": "slow"}}, "successor.preset='slow'"),
        ({"evaluation": {"demonstrations": [0, -1]}}, r"evaluation.demonstrations=\[0, -1\]: episode ids are >= 0"),
        ({"evaluation": {"demonstrations": "0-5"}}, "evaluation.demonstrations must be a list"),
        ({"selection": {"rule": "greedy"}}, r"selection.rule='greedy': choose one of \['ranking', 'ucb', 'ei'\]"),
        ({"selection": {"calibrate": "yes"}}, "selection.calibrate must be bool"),
        ({"successor": {"learning_rate": -1.0}}, "learning_rate"),
        ({"features": {"variants": ["sum"]}}, "features.variants"),
        ({"zoo": {"bc_runs": [{"episodes": 1}]}}, r"zoo\.bc_runs\[0\]"),
        ({"dataset": {"cameras": []}, "encoders": [{"name": "random"}]}, "needs images"),
        ({"evaluation": {"canonical_states": "last"}}, r"evaluation.canonical_states='last': choose from \['uniform', 'first'\]"),
        ({"dataset": {"behaviour": ""}}, "behaviour is empty"),
        ({"features": {"pca_components": -4}}, "or 0 to keep φ unreduced"),
    ],
)
def test_bad_config_names_the_key_and_the_fix(values, message):
    with pytest.raises(ValueError, match=message):
        parse_config(values)


def test_config_file_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="start from configs/quickstart.toml"):
        load_config(tmp_path / "missing.toml")
    broken = tmp_path / "broken.toml"
    broken.write_text("[dataset\nhorizon = 3")
    with pytest.raises(ValueError, match="is not valid TOML"):
        load_config(broken)
    typo = tmp_path / "typo.toml"
    typo.write_text("[evaluation]\nfold = 3\n")
    with pytest.raises(ValueError, match=r"typo\.toml: unknown key\(s\) evaluation\.fold"):
        load_config(typo)


def test_each_d_can_gets_its_own_catalog_rows():
    uniform = parse_config({}).evaluation
    first = parse_config({"evaluation": {"canonical_states": "first"}}).evaluation
    other_seed = parse_config({"evaluation": {"canonical_seed": 3}}).evaluation
    assert uniform.canonical == {"seed": 0, "first_state_only": False}
    assert first.canonical["first_state_only"] is True
    keys = {c.catalog_key("abc") for c in (uniform, first, other_seed)}
    assert len(keys) == 3 and all(k.startswith("abc-") for k in keys)


def test_the_lstd_preset_and_the_demonstrations_mark_reach_the_pipeline():
    config = parse_config({"successor": {"preset": "lstd", "lstd_features": 128},
                           "evaluation": {"demonstrations": [3, 1]}})
    assert (config.successor.method, config.successor.head, config.successor.lstd_features) == ("lstd", "mean", 128)
    assert config.evaluation.demonstration_episodes([7]) == ([1, 3], "evaluation.demonstrations")
    plain = parse_config({})
    assert plain.selection.rule == "ranking" and plain.successor.method == "lstd" and not plain.selection.calibrate
    assert parse_config({"selection": {"calibrate": True}}).selection.calibrate
    assert plain.evaluation.demonstration_episodes([7]) == ([7], "marked at import")
    assert plain.evaluation.demonstration_episodes(None) == (None, "none marked: every episode")


def test_pca_components_zero_keeps_phi_unreduced():
    assert parse_config({"features": {"pca_components": 0}}).features.pca_components is None
    assert parse_config({}).features.pca_components == 16


def test_the_pipeline_and_the_method_share_one_set_of_evaluation_defaults():
    from flows.config import EvaluationConfig
    from pi2vec_core.study import StudyConfig

    assert EvaluationConfig().study == StudyConfig()


@pytest.mark.parametrize("successor", ["", '[successor]\npreset = "lstd"\n', '[successor]\npreset = "fast"\n',
                                       '[successor]\npreset = "paper"\n', '[successor]\npreset = "fast"\nmethod = "lstd"\n'])
def test_the_cli_reads_the_psi_method_from_the_toml_as_the_parsed_config_has_it(tmp_path, successor):
    from pi2vec_cli.app import successor_method

    path = tmp_path / "config.toml"
    path.write_text(successor)
    assert successor_method(path) == load_config(path).successor.method
    path.write_text("[successor\n")  # unreadable: no workers, the run reports the file
    assert successor_method(path) == "lstd"
