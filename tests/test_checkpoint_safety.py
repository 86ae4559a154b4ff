"""A checkpoint never runs code: crafted .pt2 archives are refused before torch opens them."""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch

from pi2vec_domains.checkpoint_archive import UnsafeArchiveError, check_expression
from pi2vec_domains.policies import PolicyLoadError, load_checkpoint, probe_observations
from tests.crafted_archives import IGNORED_ROUTE, NATIVE_ROUTES, ROUTES, crafted_archive, pack, pickle_payload, plain_entries

TESTS = Path(__file__).resolve().parent


@pytest.mark.parametrize("dynamic", [False, True])
def test_a_plain_exported_policy_still_loads_and_acts(tmp_path, dynamic):
    path = tmp_path / "policy.pt2"
    path.write_bytes(pack(plain_entries(dynamic)))
    actions = load_checkpoint(path).act(probe_observations())
    assert actions.shape == (8, 4) and np.isfinite(actions).all()


@pytest.mark.parametrize("route", [r for r in ROUTES if r != IGNORED_ROUTE])
def test_a_crafted_archive_is_refused_and_its_payload_never_runs(tmp_path, route):
    marker = tmp_path / "payload-ran"
    path = tmp_path / f"{route}.pt2"
    path.write_bytes(crafted_archive(route, marker, tmp_path))
    with pytest.raises(PolicyLoadError) as refused:
        load_checkpoint(path)
    message = str(refused.value)
    assert str(path) in message and "was not opened" in message and "torch.export.save" in message
    assert not marker.exists()


def test_guard_code_in_an_archive_is_never_compiled(tmp_path):
    """Real exports carry guards_code (dict inputs, dynamic batch): the archive loads, its guards never run."""
    marker = tmp_path / "payload-ran"
    path = tmp_path / "guards.pt2"
    path.write_bytes(crafted_archive(IGNORED_ROUTE, marker, tmp_path))
    assert load_checkpoint(path).act(probe_observations()).shape == (8, 4)
    assert not marker.exists()


def test_the_crafted_archives_are_real_attacks_on_plain_torch(tmp_path):
    """Plain torch.export.load (what pi2vec used to call) runs every payload but the native one."""
    script = textwrap.dedent(f"""
        import io, sys
        from pathlib import Path
        sys.path.insert(0, {str(TESTS.parent)!r})
        import torch
        from tests.crafted_archives import ROUTES, NATIVE_ROUTES, crafted_archive
        directory = Path({str(tmp_path)!r})
        for route in ROUTES:
            if route in NATIVE_ROUTES:
                continue
            data = crafted_archive(route, directory / route, directory)
            try:
                torch.export.load(io.BytesIO(data)).module()(torch.zeros(8, 39))
            except Exception:
                pass
    """)
    environment = {k: v for k, v in os.environ.items() if not k.startswith("TORCH_FORCE")}
    subprocess.run([sys.executable, "-c", script], env=environment, check=True, capture_output=True, timeout=300)
    ran = sorted(p.name for p in tmp_path.iterdir() if p.is_file() and p.read_text() == "ran")
    assert ran == sorted(set(ROUTES) - set(NATIVE_ROUTES))


def test_no_torch_load_in_a_pi2vec_process_unpickles_code(tmp_path):
    marker = tmp_path / "payload-ran"
    payload = tmp_path / "payload.pt"
    payload.write_bytes(pickle_payload(marker))
    with pytest.raises(Exception):
        torch.load(payload, weights_only=False)  # forced to the weights-only unpickler once policies is imported
    assert not marker.exists()


@pytest.mark.parametrize("expression", ["Symbol('s77', positive=True, integer=True)", "s0 + 2*s1",
                                        "Mul(Integer(2), Symbol('s0', integer=True))", "FloorDiv(s0, 2) <= 7"])
def test_symbolic_shapes_that_torch_writes_are_accepted(expression):
    check_expression(expression)


@pytest.mark.parametrize("expression", ["__import__('os').system('id')", "s0.__class__", "open('x')",
                                        "Symbol('a; import os')", "preview(s0)", "lambda: 1"])
def test_symbolic_shapes_with_code_are_refused(expression):
    with pytest.raises(UnsafeArchiveError):
        check_expression(expression)


class DictPolicy(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.layer = torch.nn.Linear(39 + 3, 4)

    def forward(self, inputs):
        image = inputs["observation.images.corner"].mean((2, 3))
        return torch.tanh(self.layer(torch.cat([inputs["observation.state"], image], 1)))


def test_a_dict_input_program_acts_whatever_order_its_sidecar_lists_the_inputs(tmp_path):
    torch.manual_seed(0)
    module = DictPolicy().eval()
    example = {"observation.state": torch.zeros(2, 39), "observation.images.corner": torch.zeros(2, 3, 8, 8)}
    batch = torch.export.Dim("batch", min=1, max=1024)
    program = torch.export.export(module, (example,), dynamic_shapes=({k: {0: batch} for k in example},))
    path = tmp_path / "camera.pt2"
    torch.export.save(program, path)
    path.with_suffix(".json").write_text('{"inputs": {"observation.images.corner": [3, 8, 8], "observation.state": [39]}}')
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, size=(5, 8, 8, 3), dtype=np.uint8)
    states = rng.uniform(-1, 1, size=(5, 39)).astype(np.float32)
    actions = load_checkpoint(path).act_on({"observation.images.corner": frames, "observation.state": states})
    expected = module({"observation.state": torch.from_numpy(states),
                       "observation.images.corner": torch.from_numpy(frames).permute(0, 3, 1, 2).float() / 255})
    np.testing.assert_allclose(actions, expected.detach().numpy(), atol=1e-5)
