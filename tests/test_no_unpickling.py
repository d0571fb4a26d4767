"""No file mbabench reads runs code. A payload (a pickle whose `__reduce__` creates a marker file) is
planted in every format a loader may be handed: an SB3 PPO zip's `data` entry, a SB3 VecNormalize
`.pkl`, a `torch.save` of PPO's or VRL3's checkpoint, VRL3's encoder weights, the VecNormalize `.npz`,
VRL3's demo `.npz`, a demo store's zarr chunk and a run's `checkpoint.pt`. Each payload is first shown
to run when unpickled the ordinary way (so the test can fail); then the CLI, handed the file, must
refuse it in one line with exit status 2, and the marker must never appear."""

from __future__ import annotations

import base64
import dataclasses
import io
import json
import pickle
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
from cli_main import assert_one_line_error, run_main
from payloads import Payload, proven

from mbabench.io import write_json

UNPICKLES = "it would unpickle code, which mbabench never loads"


def sb3_zip(path: Path, marker: Path) -> Path:
    """An SB3 PPO zip whose `data` JSON carries a cloudpickled payload, as `PPO.save` serialises objects."""
    payload = base64.b64encode(pickle.dumps(Payload(marker))).decode()
    data = {"policy_class": {":type:": "<class 'abc.ABCMeta'>", ":serialized:": payload}}
    weights = io.BytesIO()
    torch.save({}, weights)
    path.parent.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("data", json.dumps(data))
        z.writestr("policy.pth", weights.getvalue())
        z.writestr("pytorch_variables.pth", weights.getvalue())
        z.writestr("_stable_baselines3_version", "2.9.2")
    return path


def torch_payload(path: Path, marker: Path, key: str = "policy") -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({key: Payload(marker), "task": "x"}, path)
    proven(marker, lambda: torch.load(path, weights_only=False)[key])
    return path


def npz_payload(path: Path, marker: Path, key: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:
        np.savez(f, **{key: np.array([Payload(marker)], dtype=object)})
    proven(marker, lambda: list(np.load(path, allow_pickle=True)[key]))
    return path


def ppo_folder(root: Path, marker: Path, normalize: bool = False) -> Path:
    """A DexArt PPO expert folder in mbabench's format (valid settings), beside a SB3 VecNormalize pickle."""
    from mbabench import constants as C
    from mbabench.experts import ppo

    folder = root / "dexart" / "laptop"
    folder.mkdir(parents=True, exist_ok=True)
    write_json(folder / ppo.META, {"format": ppo.FORMAT, "task": "dexart/laptop", "timesteps": 128,
                                   "suite_version": C.SUITE_VERSION["dexart"], "normalize": normalize,
                                   "profile": dataclasses.asdict(ppo.PROFILES["smoke"]), "warm_start": None,
                                   "observation_dim": 74, "action_low": [-1.0] * 22, "action_high": [1.0] * 22})
    (folder / "vecnormalize.pkl").write_bytes(pickle.dumps(Payload(marker)))  # SB3's own format: never opened
    return folder


@pytest.fixture
def marker(tmp_path):
    path = tmp_path / "payload-ran"
    yield path
    assert not path.exists(), "a planted payload ran"


def test_the_sb3_zip_payload_is_real(tmp_path, marker):
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.save_util import load_from_zip_file

    zip_path = sb3_zip(tmp_path / "ppo.zip", marker)
    proven(marker, lambda: load_from_zip_file(zip_path, device="cpu"))


SB3_ZIP = "an SB3 zip checkpoint, which mbabench no longer reads"


@pytest.mark.parametrize("args", [
    ("eval-expert", "--task", "dexart/laptop", "--episodes", "1", "--expert", "{root}"),
    ("eval-expert", "--task", "dexart/laptop", "--episodes", "1", "--expert", "{root}/dexart/laptop/ppo.zip"),
    ("generate-demos", "--tasks", "dexart/laptop", "--episodes", "1", "--expert", "{root}", "--out", "{tmp}/data"),
    ("generate-demos", "--tasks", "dexart/laptop", "--episodes", "1", "--expert", "{root}", "--dexart-expert", "ppo",
     "--out", "{tmp}/data"),
    ("train-expert", "--task", "dexart/laptop", "--profile", "smoke", "--out", "{root}"),
], ids=["eval-expert-folder", "eval-expert-file", "generate-demos-auto", "generate-demos-ppo", "train-expert-resume"])
def test_an_sb3_ppo_zip_is_refused_unread(args, tmp_path, marker, monkeypatch, capsys):
    root = tmp_path / "experts"
    ppo_folder(root, marker)
    sb3_zip(root / "dexart" / "laptop" / "ppo.zip", marker)
    code, err = run_main(monkeypatch, capsys, *(a.format(root=root, tmp=tmp_path) for a in args))
    assert_one_line_error(code, err, SB3_ZIP)
    assert not (tmp_path / "data").exists()


@pytest.mark.parametrize("verb", ["eval-expert", "train-expert"])
def test_a_pickled_ppo_checkpoint_is_refused(verb, tmp_path, marker, monkeypatch, capsys):
    from mbabench.experts import ppo

    root = tmp_path / "experts"
    torch_payload(ppo_folder(root, marker) / ppo.CHECKPOINT, marker)
    extra = ("--expert", root, "--episodes", "1") if verb == "eval-expert" else ("--out", root, "--profile", "smoke")
    code, err = run_main(monkeypatch, capsys, verb, "--task", "dexart/laptop", *extra)
    assert_one_line_error(code, err, UNPICKLES)


def test_an_sb3_zip_under_the_new_name_is_refused(tmp_path, marker, monkeypatch, capsys):
    from mbabench.experts import ppo

    root = tmp_path / "experts"
    sb3_zip(ppo_folder(root, marker) / ppo.CHECKPOINT, marker)
    code, err = run_main(monkeypatch, capsys, "eval-expert", "--task", "dexart/laptop", "--expert", root)
    assert_one_line_error(code, err, "corrupt or not a mbabench checkpoint")


def test_a_pickled_vecnormalize_npz_is_refused(tmp_path, marker, monkeypatch, capsys):
    from mbabench.experts import ppo

    root = tmp_path / "experts"
    folder = ppo_folder(root, marker, normalize=True)
    torch.save({"policy": {}}, folder / ppo.CHECKPOINT)
    npz_payload(folder / ppo.NORMALIZE, marker, "obs_mean")
    code, err = run_main(monkeypatch, capsys, "eval-expert", "--task", "dexart/laptop", "--expert", root)
    assert_one_line_error(code, err, "not a readable VecNormalize statistics file")


@pytest.mark.parametrize("where", ["eval-expert", "train-expert-resume", "train-expert-encoder"])
def test_a_pickled_vrl3_checkpoint_or_encoder_is_refused(where, tmp_path, marker, monkeypatch, capsys):
    from mbabench.experts import vrl3

    root = tmp_path / "experts"
    if where == "train-expert-encoder":
        evil = torch_payload(tmp_path / "encoder.pt", marker, key="state_dict")
        args = ("train-expert", "--task", "adroit/door", "--profile", "smoke", "--no-resume", "--encoder", evil,
                "--out", root, "--device", "cpu")
    else:
        evil = torch_payload(root / "adroit" / "door" / vrl3.CHECKPOINT, marker, key="agent")
        args = (("eval-expert", "--task", "adroit/door", "--episodes", "1", "--expert", evil) if where == "eval-expert"
                else ("train-expert", "--task", "adroit/door", "--profile", "smoke", "--out", root, "--device", "cpu"))
    code, err = run_main(monkeypatch, capsys, *args)
    assert_one_line_error(code, err, UNPICKLES)


def test_pickled_vrl3_demos_are_refused(tmp_path, marker, monkeypatch, capsys):
    evil = npz_payload(tmp_path / "demos.npz", marker, "actions_0")
    code, err = run_main(monkeypatch, capsys, "train-expert", "--task", "adroit/door", "--profile", "smoke",
                         "--no-resume", "--demos", evil, "--out", tmp_path / "experts", "--device", "cpu")
    assert_one_line_error(code, err, "demo 0 is not plain numbers")


def test_a_demo_store_with_a_pickled_chunk_is_refused(tmp_path, marker, monkeypatch, capsys):
    """zarr's v2 format allows object arrays encoded by numcodecs' Pickle codec: the store must not decode one."""
    import zarr

    store = tmp_path / "door.zarr"
    root = zarr.open_group(str(store), mode="w", zarr_format=2)
    root.create_group("meta").create_array("episode_ends", data=np.array([1], np.int64))
    root.create_group("data").create_array("state", data=np.zeros((1, 4), np.float32))
    evil = store / "data" / "action"
    evil.mkdir()
    (evil / ".zarray").write_text(json.dumps({
        "zarr_format": 2, "shape": [1], "chunks": [1], "dtype": "|O", "compressor": None, "fill_value": None,
        "filters": [{"id": "pickle", "protocol": 5}], "order": "C", "dimension_separator": "."}))
    chunk = pickle.dumps(np.array([Payload(marker)], dtype=object), protocol=5)
    proven(marker, lambda: list(pickle.loads(chunk)))
    (evil / "0").write_bytes(chunk)
    code, err = run_main(monkeypatch, capsys, "train-expert", "--task", "adroit/door", "--profile", "smoke",
                         "--no-resume", "--demos", store, "--out", tmp_path / "experts", "--device", "cpu")
    assert_one_line_error(code, err, str(store))


def test_a_pickled_run_checkpoint_is_refused(toy_demos, toy_env, tmp_path, marker, monkeypatch, capsys):
    from mbabench import constants as C
    from mbabench.train import train_run

    folder = train_run("metaworld/drawer-open", "dp3", 0, "smoke", out=tmp_path / "runs", demos=toy_demos,
                       overrides={"training.num_epochs": "1", "eval.episodes": "1", "eval.max_steps": "8"}, progress=False)
    torch_payload(folder / C.RUN_CHECKPOINT, marker, key="model")
    code, err = run_main(monkeypatch, capsys, "eval", "--run", folder, "--device", "cpu", "--episodes", "1")
    assert_one_line_error(code, err, UNPICKLES)
