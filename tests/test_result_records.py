"""A store holds data, not code: cache records are plain JSON, and anything else is a cache miss."""

import ast
import base64
import json
from pathlib import Path

import numpy as np
import pytest
from prefect._internal.result_records import ResultRecord, ResultRecordMetadata
from prefect.serializers import JSONSerializer, PickleSerializer

from pi2vec_domains.protocol import DatasetSpec
from tasks.records import ActionsRef, DatasetRef, FeaturesRef, PolicyFile, TrainedPsi
from tasks.result_records import PlainJSON, UntrustedRecordError, checked_record
from tests.crafted_archives import pickle_payload

ROOT = Path(__file__).resolve().parents[1]
PROJECT = ("pi2vec_core", "storage", "tasks", "flows", "deploy", "pi2vec_cli", "bench")


def record(serializer, result) -> bytes:
    return ResultRecord(metadata=ResultRecordMetadata(serializer=serializer, storage_key="k"), result=result).serialize()


def test_a_plain_json_record_round_trips():
    value = {"path": "actions/x.parquet", "psi": [0.5, np.float32(1.5)], "steps": np.int64(3), "none": None}
    content = checked_record(record(PlainJSON(), value), "r")
    assert ResultRecord.deserialize(content).result == {"path": "actions/x.parquet", "psi": [0.5, 1.5], "steps": 3,
                                                        "none": None}


DATASET = DatasetRef("datasets/d", "d-key", "a" * 64, 12, ("corner",), DatasetSpec(3, 2, {"corner": (8, 8)}, (-1.0, 1.0)),
                     {"corner": "JPEG"}, (0, 2))


@pytest.mark.parametrize("value", [
    DATASET, ActionsRef("actions/p/d.parquet", "b" * 64), FeaturesRef("features/x.parquet", "c" * 64, 4, "random:1"),
    TrainedPsi((0.5, 1.5), "k", "sf/p/k.pt", 30, True),
    PolicyFile("ckpt", "/models/ckpt.pt", "checkpoint", False, "door@corner", {"inputs": {}}, "ik", "pid", (1.0,)),
    {"views": [FeaturesRef("a", "b", 2)], "n": 1}])
def test_a_pipeline_record_round_trips_as_its_own_type(value):
    content = checked_record(record(PlainJSON(), value), "r")
    assert ResultRecord.deserialize(content).result == value


@pytest.mark.parametrize("tagged", [
    {"__record__": "builtins.exec", "fields": {}},  # a type pi2vec does not write: never looked up by name
    {"__record__": "DatasetRef", "fields": {"path": "x"}},  # a record that does not read back
    {"__record__": "ActionsRef", "fields": ["x"]}])
def test_a_result_naming_another_record_type_or_a_broken_record_is_refused(tagged):
    content = json.loads(record(PlainJSON(), {"sha": "x"}))
    content["result"] = json.dumps(tagged)
    with pytest.raises(UntrustedRecordError):
        checked_record(json.dumps(content).encode(), "r")


def test_a_result_that_is_not_plain_data_is_refused_when_written():
    with pytest.raises(Exception) as refused:
        record(PlainJSON(), {"model": object()})
    assert "not plain data" in str(refused.value.__cause__)


def test_a_pickled_record_would_run_its_payload_in_prefect_and_is_refused_here(tmp_path):
    marker = tmp_path / "payload-ran"
    crafted = json.loads(record(PlainJSON(), {"sha": "x"}))
    crafted["metadata"]["serializer"] = {"type": "pickle", "picklelib": "cloudpickle", "picklelib_version": None}
    crafted["result"] = base64.b64encode(pickle_payload(marker)).decode()
    content = json.dumps(crafted).encode()
    with pytest.raises(UntrustedRecordError, match="another serializer"):
        checked_record(content, "r")
    assert not marker.exists()
    ResultRecord.deserialize(content)  # what Prefect's own storage does with it
    assert marker.read_text() == "ran"


@pytest.mark.parametrize("serializer", [PickleSerializer(), JSONSerializer(),
                                        JSONSerializer(object_decoder="builtins.exec")])
def test_records_of_any_other_serializer_are_refused(serializer):
    with pytest.raises(UntrustedRecordError):
        checked_record(record(serializer, {"sha": "x"}), "r")


@pytest.mark.parametrize("content", [b"", b"{\"metadata\": {", b"[1, 2]", b"\x80\x04K\x01.",
                                     b'{"metadata": {"serializer": {"type": "pi2vec-json"}}, "result": "{"}',
                                     b'{"data": "x", "serializer": {"type": "pi2vec-json"}}'])
def test_truncated_or_foreign_records_are_refused(content):
    with pytest.raises(UntrustedRecordError):
        checked_record(content, "r")


UNPICKLING_MODULES = {"pickle", "cloudpickle", "dill", "joblib", "marshal", "shelve", "_pickle"}


def project_calls():
    """(file, dotted callee, call node) of every call in the project's code (comments and docstrings aside)."""
    for package in PROJECT:
        for path in (ROOT / package).rglob("*.py"):
            tree = ast.parse(path.read_text())
            imported = {alias.asname or alias.name for node in ast.walk(tree) if isinstance(node, ast.Import)
                        for alias in node.names}
            for node in ast.walk(tree):
                if isinstance(node, (ast.Import, ast.ImportFrom)):
                    names = [node.module or ""] if isinstance(node, ast.ImportFrom) else [a.name for a in node.names]
                    for name in names:
                        assert name.split(".")[0] not in UNPICKLING_MODULES, f"{path}: imports {name}"
                if isinstance(node, ast.Call):
                    yield path.relative_to(ROOT).as_posix(), ast.unparse(node.func), node, imported


def keyword(call, name):
    return next((ast.unparse(k.value) for k in call.keywords if k.arg == name), None)


def test_no_project_code_unpickles_a_file():
    for path, callee, call, _ in project_calls():
        assert keyword(call, "weights_only") != "False", (path, callee)
        assert keyword(call, "allow_pickle") != "True", (path, callee)
        assert callee not in ("yaml.load", "yaml.unsafe_load", "pd.read_pickle", "pandas.read_pickle", "eval",
                              "exec"), (path, callee)


def test_every_torch_and_numpy_load_is_restricted_and_results_go_through_the_store_serializer():
    for path, callee, call, _ in project_calls():
        if callee == "torch.load":
            assert keyword(call, "weights_only") == "True", path
        elif callee == "torch.export.load":  # only the checked, repacked archive
            assert (path, ast.unparse(call.args[0])) == ("pi2vec_domains/policies.py", "archive")
        elif callee in ("np.load", "numpy.load"):
            assert keyword(call, "allow_pickle") in (None, "False"), path  # numpy's default refuses pickles
        elif keyword(call, "result_storage") or keyword(call, "result_serializer"):
            assert path == "tasks/common.py", path
