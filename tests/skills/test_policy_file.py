"""Policy files cannot run code (issue 19, item 2).

A stable-baselines3 zip holds cloudpickled objects; ``TD3.load`` on a hostile
one runs its payload.  The shipped policies are weights plus JSON, checked
against ``skills/policies/SHA256SUMS``; a user's zip is read without
unpickling (``policy.pth`` with ``torch.load(weights_only=True)``), or refused
with one line unless trusted.
"""

from __future__ import annotations

import base64
import io
import json
import pickle
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest

from skills.placing import PlaceBlockEnv, held_out_seeds
from skills.placing import evaluate as evaluate_place
from skills.placing.policies import (
    POLICY_DIR,
    PolicyFileError,
    PolicyTampered,
    PolicyUnsafe,
    load_policy,
    load_shipped,
    shipped_files,
)
from skills.placing.policy_file import (
    ActorPredictor,
    convert_sb3_zip,
    load_policy_file,
    read_sb3_zip,
    read_sha256sums,
)
from skills.placing.spaces import ACTION_HIGH, ACTION_LOW
from skills.placing.train import TrainConfig, train
from tamp.errors import TampError

BLOCKS = ["rect", "sl"]


class _Payload:
    """Unpickling this creates ``marker``: what a hostile policy file would do (and worse)."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self):
        return (exec, (f"open({self.marker!r}, 'w').write('pwned')",))


def _rewrite_zip(src: Path, dst: Path, replace: dict[str, bytes]) -> Path:
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            zout.writestr(item.filename, replace.get(item.filename, zin.read(item.filename)))
    return dst


def _one_line_error(exc: pytest.ExceptionInfo) -> str:
    msg = str(exc.value)
    assert isinstance(exc.value, TampError) and "\n" not in msg and len(msg) < 500, msg
    return msg


@pytest.fixture(scope="module")
def user_zip(tmp_path_factory) -> Path:
    """A plain SB3 TD3 zip from a tiny training run (a few hundred steps; the actor learnt a little)."""
    out = tmp_path_factory.mktemp("run")
    cfg = TrainConfig(
        block="rect", steps=200, learning_starts=100, batch_size=32, net_arch=(32, 32), eval_every=10_000,
        eval_episodes=1, checkpoint_every=10_000, buffer_size=5_000, actor_warmup=0,
    )  # fmt: skip
    return train(cfg, out, progress=False)


def _observations(n: int = 3) -> np.ndarray:
    env = PlaceBlockEnv(block="rect", action_space="cartesian", residual=True, exact_reset=True)
    try:
        obs = [env.reset(seed=s)[0] for s in held_out_seeds(n)]
    finally:
        env.close()
    rng = np.random.default_rng(0)
    return np.vstack([np.array(obs), rng.normal(size=(8, len(obs[0])))]).astype(np.float32)


# --------------------------------------------------------------------------- hostile zips


def test_payload_is_real(tmp_path):
    # the payload the tests below plant does run when unpickled, so "no file" below means "not unpickled"
    marker = tmp_path / "ran"
    pickle.loads(pickle.dumps(_Payload(marker)))
    assert marker.read_text() == "pwned"


def test_payload_in_data_entry_never_runs(user_zip, tmp_path):
    marker = tmp_path / "ran"
    data = json.loads(zipfile.ZipFile(user_zip).read("data"))
    blob = base64.b64encode(pickle.dumps(_Payload(marker))).decode()
    for key in ("observation_space", "action_space", "learning_rate", "lr_schedule", "action_noise"):
        data[key] = {**data[key], ":serialized:": blob} if isinstance(data[key], dict) else {":serialized:": blob}
    evil = _rewrite_zip(user_zip, tmp_path / "evil.zip", {"data": json.dumps(data).encode()})
    predictor, _, name = load_policy(str(evil), "rect")  # the payload is in fields never decoded
    assert isinstance(predictor, ActorPredictor) and name == "evil.zip"
    predictor.predict(_observations(1)[0])
    assert not marker.exists()


def test_payload_in_policy_kwargs_is_refused_in_one_line(user_zip, tmp_path):
    marker = tmp_path / "ran"
    data = json.loads(zipfile.ZipFile(user_zip).read("data"))
    blob = base64.b64encode(pickle.dumps(_Payload(marker))).decode()
    data["policy_kwargs"] = {":type:": "<class 'dict'>", ":serialized:": blob}
    evil = _rewrite_zip(user_zip, tmp_path / "evil.zip", {"data": json.dumps(data).encode()})
    with pytest.raises(PolicyUnsafe) as exc:
        load_policy(str(evil), "rect")
    assert "--trust-policy" in _one_line_error(exc)
    assert not marker.exists()


@pytest.mark.parametrize("how", ["raw_pickle", "torch_save"])
def test_payload_in_policy_pth_neither_runs_nor_crashes(user_zip, tmp_path, how):
    import torch

    marker = tmp_path / "ran"
    if how == "raw_pickle":
        pth = pickle.dumps({"actor.mu.0.weight": _Payload(marker)})
    else:
        buf = io.BytesIO()
        torch.save({"actor.mu.0.weight": _Payload(marker)}, buf)
        pth = buf.getvalue()
    evil = _rewrite_zip(user_zip, tmp_path / "evil.zip", {"policy.pth": pth})
    with pytest.raises(PolicyUnsafe) as exc:
        load_policy(str(evil), "rect")
    assert "policy.pth" in _one_line_error(exc)
    assert not marker.exists()


def test_cli_refuses_a_payload_zip_in_one_line(user_zip, tmp_path, capsys):
    marker = tmp_path / "ran"
    evil = _rewrite_zip(user_zip, tmp_path / "evil.zip", {"policy.pth": pickle.dumps(_Payload(marker))})
    assert evaluate_place.main(["--policy", str(evil), "--episodes", "1", "--no-progress"]) == 2
    err = [line for line in capsys.readouterr().err.strip().splitlines() if not line.startswith("note:")]
    assert len(err) == 1 and err[0].startswith("error:") and "evil.zip" in err[0], err
    assert not marker.exists()


def test_garbage_files_are_one_line_errors(tmp_path):
    bad = tmp_path / "bad.zip"
    bad.write_bytes(b"not a zip at all")
    with pytest.raises(PolicyFileError) as exc:
        load_policy(str(bad), "rect")
    _one_line_error(exc)
    other = tmp_path / "other.zip"
    with zipfile.ZipFile(other, "w") as z:
        z.writestr("hello.txt", "hi")
    with pytest.raises(PolicyFileError, match="no 'data' entry"):
        load_policy(str(other), "rect")


def test_custom_activation_is_refused_unless_trusted(tmp_path):
    import torch
    from stable_baselines3 import TD3

    env = PlaceBlockEnv(block="rect", action_space="cartesian", residual=True)
    try:
        model = TD3("MlpPolicy", env, policy_kwargs={"net_arch": [16], "activation_fn": torch.nn.Tanh}, device="cpu")
        model.save(tmp_path / "tanh.zip")
    finally:
        env.close()
    path = tmp_path / "tanh.zip"
    with pytest.raises(PolicyUnsafe, match="trust-policy") as exc:
        load_policy(str(path), "rect")
    _one_line_error(exc)
    predictor, _, _ = load_policy(str(path), "rect", trust=True)  # the user vouches for it: TD3.load
    obs = _observations(1)
    ref, _ = TD3.load(path, device="cpu").predict(obs, deterministic=True)
    assert np.array_equal(predictor.predict(obs, deterministic=True)[0], ref)


# --------------------------------------------------------------------------- shipped policies


def test_shipped_policies_are_weights_and_json_with_checksums():
    names = sorted(p.name for p in POLICY_DIR.iterdir())
    assert not [n for n in names if n.endswith(".zip")], names  # no pickles shipped
    recorded = read_sha256sums(POLICY_DIR / "SHA256SUMS")
    for block in BLOCKS:
        for name in shipped_files(block):
            assert name in recorded and name in names


@pytest.mark.parametrize("block", BLOCKS)
def test_converted_shipped_policies_give_the_recorded_actions(block):
    from skills.placing.ship import actions_on

    predictor, env_kwargs, name = load_policy("td3", block)
    assert isinstance(predictor, ActorPredictor) and name == f"place_{block}.pt"
    record = json.loads((POLICY_DIR / f"place_{block}.train.json").read_text())
    assert np.allclose(actions_on(predictor, record["reference_observations"]), record["reference_actions"], atol=1e-4)


@pytest.mark.parametrize("which", [".pt", ".policy.json", ".env.json"])
def test_a_modified_shipped_file_fails_its_sha256(tmp_path, which):
    for name in [*shipped_files("rect"), "SHA256SUMS"]:
        shutil.copyfile(POLICY_DIR / name, tmp_path / name)
    load_shipped("rect", tmp_path)  # the untouched copy loads
    target = tmp_path / f"place_rect{which}"
    raw = bytearray(target.read_bytes())
    if which == ".pt":
        raw[len(raw) // 2] ^= 0x01  # one bit in the weights
    elif which == ".policy.json":  # a wider action bound
        old, new = '"action_high": [\n      1.0', '"action_high": [\n      2.0'
        assert old in raw.decode()
        raw = bytearray(raw.decode().replace(old, new, 1).encode())
    else:  # a bigger residual
        env = json.loads(raw.decode())
        env["residual_scale"] *= 5
        raw = bytearray(json.dumps(env, indent=2).encode())
    target.write_bytes(bytes(raw))
    with pytest.raises(PolicyTampered) as exc:
        load_shipped("rect", tmp_path)
    assert "SHA-256" in _one_line_error(exc)


def test_weights_checked_against_their_config_even_outside_the_package(tmp_path):
    for name in shipped_files("sl"):
        shutil.copyfile(POLICY_DIR / name, tmp_path / name)
    load_policy_file(tmp_path / "place_sl.pt")
    raw = bytearray((tmp_path / "place_sl.pt").read_bytes())
    raw[-200] ^= 0xFF
    (tmp_path / "place_sl.pt").write_bytes(bytes(raw))
    with pytest.raises(PolicyTampered):
        load_policy(str(tmp_path / "place_sl.policy.json"), "sl")


# --------------------------------------------------------------------------- a user's plain zip


def test_users_plain_zip_loads_without_unpickling_and_acts_like_td3_load(user_zip, tmp_path, monkeypatch):
    from stable_baselines3 import TD3

    obs = _observations()
    ref_batch, _ = TD3.load(user_zip, device="cpu").predict(obs, deterministic=True)
    ref_one, _ = TD3.load(user_zip, device="cpu").predict(obs[0], deterministic=True)
    assert np.ptp(ref_batch, axis=0).max() > 0  # not a constant function

    def no_unpickling(*a, **k):
        raise AssertionError("TD3.load called")

    monkeypatch.setattr(TD3, "load", no_unpickling)
    monkeypatch.setattr(pickle, "loads", no_unpickling)  # nor anything that unpickles by hand
    predictor, env_kwargs, name = load_policy(str(user_zip), "rect")
    assert isinstance(predictor, ActorPredictor) and name == user_zip.name
    assert env_kwargs["residual"] is True  # from the .env.json next to it
    assert predictor.spec.hidden == (32, 32)  # derived from the tensors' shapes
    batch, state = predictor.predict(obs, deterministic=True)
    one, _ = predictor.predict(obs[0], deterministic=True)
    assert state is None and batch.dtype == ref_batch.dtype and one.shape == ref_one.shape == (7,)
    assert np.array_equal(batch, ref_batch) and np.array_equal(one, ref_one)

    # ship.py's conversion gives the same actor in the safe format
    weights, config = convert_sb3_zip(user_zip, tmp_path / "place_rect", ACTION_LOW, ACTION_HIGH)
    doc = json.loads(config.read_text())
    assert doc["actor"]["hidden"] == [32, 32] and doc["weights"] == weights.name
    assert np.array_equal(load_policy_file(config).predict(obs)[0], ref_batch)


def test_read_sb3_zip_reports_the_architecture(user_zip):
    actor = read_sb3_zip(user_zip)
    assert (actor.obs_dim, actor.hidden, actor.action_dim) == (84, (32, 32), 7)
    assert actor.info["num_timesteps"] == 200


def test_ship_converts_a_run_into_the_safe_format(user_zip, tmp_path, monkeypatch, capsys):
    from skills.placing import policies, ship

    monkeypatch.setattr(policies, "POLICY_DIR", tmp_path)
    monkeypatch.setattr(ship, "POLICY_DIR", tmp_path)
    assert ship.main([str(user_zip.parent), "--which", "final", "--episodes", "1"]) == 0
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["SHA256SUMS", *sorted([*shipped_files("rect"), "place_rect.train.json"])]
    record = json.loads((tmp_path / "place_rect.train.json").read_text())
    predictor, env_kwargs, name = load_policy("td3", "rect")  # from tmp_path, checksums and all
    assert name == "place_rect.pt"
    assert np.allclose(ship.reference_actions(predictor, env_kwargs), record["reference_actions"], atol=1e-6)
    on_recorded = ship.actions_on(predictor, record["reference_observations"])
    assert np.allclose(on_recorded, record["reference_actions"], atol=1e-6)
    source = json.loads((tmp_path / "place_rect.policy.json").read_text())["source"]
    assert source["sb3_zip"] == user_zip.name and source["num_timesteps"] == 200
