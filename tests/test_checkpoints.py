"""Checksummed checkpoints: a damaged run file is an error naming it, and the CLI says so in one line."""

import json
import re

import pytest
import torch
from typer.testing import CliRunner

from baselines.bc import BCConfig
from exicl_algos.checkpoints import CheckpointError, load_checkpoint, read_json, save_checkpoint
from exicl_algos.cli import app

ENV_ID = "ExICL/PointMaze-UMaze-v0"


def _state() -> dict:
    model = torch.nn.Linear(4, 3)
    return {"model": model.state_dict(), "step": 7, "losses": {"bc_loss": 0.25}, "generator": torch.Generator().get_state()}


def _payload_span(path) -> tuple[int, int]:
    """Where the checkpoint's payload bytes lie inside the file."""
    payload = torch.load(path, weights_only=True)["payload"].numpy().tobytes()
    start = path.read_bytes().find(payload)
    assert start >= 0
    return start, len(payload)


def _flip(path, offset: int) -> None:
    raw = bytearray(path.read_bytes())
    raw[offset] ^= 0x01
    path.write_bytes(bytes(raw))


def _same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(
        torch.equal(a[k], b[k]) if isinstance(a[k], torch.Tensor) else (_same(a[k], b[k]) if isinstance(a[k], dict) else a[k] == b[k])
        for k in a
    )


def test_roundtrip(tmp_path):
    state = _state()
    save_checkpoint(state, tmp_path / "model.pt")
    assert _same(load_checkpoint(tmp_path / "model.pt"), state)
    assert [p.name for p in tmp_path.iterdir()] == ["model.pt"]  # no temporary file left behind


def test_a_flipped_payload_byte_names_the_file(tmp_path):
    path = tmp_path / "bc.pt"
    save_checkpoint(_state(), path)
    start, length = _payload_span(path)
    _flip(path, start + length // 2)
    with pytest.raises(CheckpointError, match=r"bc\.pt is damaged \(its SHA-256 checksum does not match.*exicl train"):
        load_checkpoint(path)


def test_no_flipped_byte_loads_silently(tmp_path):
    """Wherever a bit flips, the load fails or returns exactly what was saved (a flip in unused bytes)."""
    path = tmp_path / "model.pt"
    state = _state()
    save_checkpoint(state, path)
    intact = path.read_bytes()
    for offset in range(0, len(intact), max(1, len(intact) // 300)):
        path.write_bytes(intact)
        _flip(path, offset)
        try:
            loaded = load_checkpoint(path)
        except CheckpointError as err:
            assert str(path) in str(err) and "\n" not in str(err)
            continue
        assert _same(loaded, state), f"flip at byte {offset} loaded different contents"


def test_a_truncated_file_names_the_file(tmp_path):
    path = tmp_path / "diffusion.pt"
    save_checkpoint(_state(), path)
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(CheckpointError, match=r"diffusion\.pt is damaged"):
        load_checkpoint(path)
    path.write_bytes(b"")
    with pytest.raises(CheckpointError, match=r"diffusion\.pt is damaged"):
        load_checkpoint(path)


def test_a_plain_torch_file_is_refused(tmp_path):
    path = tmp_path / "value.pt"
    torch.save(_state(), path)  # no checksum: written by an older version
    with pytest.raises(CheckpointError, match=r"value\.pt is not an exicl-checkpoint/1 file"):
        load_checkpoint(path)


def test_a_missing_file_is_still_file_not_found(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_checkpoint(tmp_path / "absent.pt")


def test_damaged_json_names_the_file(tmp_path):
    path = tmp_path / "run.json"
    path.write_text('{"method": "bc", "env_')
    with pytest.raises(CheckpointError, match=r"run\.json is damaged \(not valid JSON"):
        read_json(path)
    path.write_text(json.dumps({"method": "bc"}))
    assert read_json(path) == {"method": "bc"}


def _error_line(result) -> str:
    """The command's output, checked to hold no traceback, with typer's error box unwrapped."""
    assert result.exception is None or isinstance(result.exception, SystemExit), result.exception
    assert "Traceback" not in result.output
    return " ".join(re.sub("[│╭╮╰╯─]", " ", result.output).split())


@pytest.mark.parametrize(
    "extra, out_is_a_file, message",
    [
        (["--seed", "-1"], False, "--seed"),
        (["--threads", "0"], False, "--threads"),
        ([], True, "is a file, not a directory"),
    ],
)
def test_train_refuses_bad_arguments_before_writing(tmp_path, extra, out_is_a_file, message):
    out = tmp_path / "run"
    if out_is_a_file:
        out.write_text("not a directory\n")
    before = sorted(tmp_path.rglob("*"))
    args = ["train", "--env", ENV_ID, "--algo", "bc", "--out", str(out), "--threads", "1", *extra]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 2  # click's usage error
    assert message in _error_line(result)
    assert sorted(tmp_path.rglob("*")) == before  # nothing written, not even config.json


def test_evaluate_names_a_damaged_checkpoint(tiny_umaze_data, tmp_path, monkeypatch):
    torch.set_num_threads(1)
    small = BCConfig(tiny_umaze_data, steps=20, batch_size=16)
    monkeypatch.setattr(BCConfig, "for_profile", classmethod(lambda cls, *a: small))
    runner, run = CliRunner(), tmp_path / "bc"
    trained = runner.invoke(app, ["train", "--env", tiny_umaze_data, "--algo", "bc", "--out", str(run), "--threads", "1"])
    assert trained.exit_code == 0, trained.output
    evaluate = ["evaluate", "--run", str(run), "--episodes", "1", "--threads", "1", "--json"]
    assert runner.invoke(app, evaluate).exit_code == 0
    start, length = _payload_span(run / "bc.pt")
    _flip(run / "bc.pt", start + length // 2)
    result = runner.invoke(app, evaluate)
    assert result.exit_code == 1
    _error_line(result)
    assert result.output.startswith("error: ") and result.output.count("\n") == 1  # one line
    assert str(run / "bc.pt") in result.output and "checksum" in result.output
    # A damaged run.json is named the same way, not blamed on --run.
    (run / "run.json").write_text("{")
    result = runner.invoke(app, evaluate)
    assert result.exit_code == 1 and str(run / "run.json") in _error_line(result) and "--run" not in result.output
