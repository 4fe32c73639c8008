"""No code runs from a file: shipped priors load pickle-free and hash-checked, user paths need trusted=True."""

import base64
import io
import json
import pathlib
import pickle
import shutil
import subprocess
import sys
import zipfile

import numpy as np
import pytest
import torch

from residual_mppi_gym import assets
from residual_mppi_gym.errors import CorruptFileError, UntrustedFileError
from residual_mppi_gym.pipelines.train_prior import algo_class
from residual_mppi_gym.priors import SB3Prior, allowlists
from residual_mppi_gym.utils.integrity import content_digest, seal_json
from residual_mppi_gym.utils.pipeline import file_hashes

SHIPPED = assets.ASSETS / "priors"
#: content_digest([obs mean, obs var, count, clip_obs, epsilon]) of the VecNormalize pickles the .npz replaced.
PICKLED_STATS = {
    "ant_ppo": "eaac961e4f662bf8b158b9de3fc5c974832fe54a47adb7c436f7ed505b9d5e3c",
    "racetrack_ppo": "264d8cb94f2078a391fac151d9577545e7ea6216d0e7160b8dcbb10814b00cd5",
}
#: Normalizing priors whose statistics the trainer wrote as .npz from the start (no pickle ever existed to compare with).
BORN_NPZ = {"racetrack_grip_ppo", "ant_ppo_v2"}


class _Payload:
    """Unpickling it creates ``marker``: what a malicious file could do instead."""

    def __init__(self, marker: pathlib.Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (pathlib.Path.touch, (pathlib.Path(self.marker),))


def _malicious_zip(path: pathlib.Path, marker: pathlib.Path, source: pathlib.Path = SHIPPED / "pendulum_sac" / "model.zip"):
    """A copy of ``source`` whose pickled ``policy_class`` entry touches ``marker`` when unpickled."""
    with zipfile.ZipFile(source) as archive:
        entries = {name: archive.read(name) for name in archive.namelist()}
    data = json.loads(entries["data"])
    data["policy_class"][":serialized:"] = base64.b64encode(pickle.dumps(_Payload(marker), protocol=4)).decode()
    entries["data"] = json.dumps(data).encode()
    with zipfile.ZipFile(path, "w") as archive:
        for name, blob in entries.items():
            archive.writestr(name, blob)
    return path


@pytest.fixture
def evil(tmp_path):
    """A prior folder whose model.zip and vecnormalize.pkl would each touch a marker when unpickled."""
    folder = tmp_path / "evil"
    folder.mkdir()
    markers = {"zip": tmp_path / "zip_ran", "pkl": tmp_path / "pkl_ran"}
    _malicious_zip(folder / "model.zip", markers["zip"])
    (folder / "vecnormalize.pkl").write_bytes(pickle.dumps(_Payload(markers["pkl"])))
    manifest = {"algo": "SAC", "env_id": "Pendulum-v1", "vec_normalize": "vecnormalize.pkl"}
    (folder / "manifest.json").write_text(json.dumps(seal_json(manifest)))  # sealed: whoever edits a file can seal it
    return folder, markers


def test_user_paths_need_trusted_and_nothing_runs_without_it(evil, tmp_path):
    folder, markers = evil
    with pytest.raises(UntrustedFileError, match=r"(?s)evil.*trusted=True"):
        assets.load_prior(path=folder)
    with pytest.raises(UntrustedFileError, match=r"(?s)model\.zip.*trusted=True"):
        SB3Prior.from_file(folder / "model.zip", algo="SAC")
    with pytest.raises(UntrustedFileError, match=r"(?s)vecnormalize\.pkl.*trusted=True"):
        assets.load_vec_normalize(folder / "vecnormalize.pkl")
    with pytest.raises(UntrustedFileError, match=r"load_prior\(path=\.\.\., trusted=True\)"):
        assets.load_prior(str(folder))  # a path given as a name, as load_prior("/some/dir") once accepted
    from residual_mppi_gym.pipelines.dynamics_study import load_study_prior
    from residual_mppi_gym.pipelines.imitation import ImitationConfig, load_expert

    with pytest.raises(UntrustedFileError, match="trusted=True"):
        load_expert(ImitationConfig(expert=str(folder / "model.zip"), env_id="Pendulum-v1", episodes=2))
    with pytest.raises(UntrustedFileError, match="trusted=True"):
        load_study_prior(str(folder / "model.zip"))
    from residual_mppi_gym.pipelines.imitation import main as imitation_main

    threads = torch.get_num_threads()  # the pipeline sets its own
    with pytest.raises(SystemExit):
        imitation_main(["--expert", str(folder / "model.zip"), "--env-id", "Pendulum-v1", "--out", str(tmp_path / "bc")])
    torch.set_num_threads(threads)
    assert not markers["zip"].exists() and not markers["pkl"].exists()
    # The payloads are real: trusting the files runs them.
    with pytest.raises(Exception):  # noqa: B017 - the payload returns None where SB3 expects a class
        assets.load_prior(path=folder, trusted=True)
    assert markers["zip"].exists()
    with pytest.raises(CorruptFileError, match="should hold an SB3 VecNormalize"):
        assets.load_vec_normalize(folder / "vecnormalize.pkl", trusted=True)
    assert markers["pkl"].exists()


def test_resume_loads_only_checkpoints_the_trainer_listed(tmp_path):
    from residual_mppi_gym.pipelines.prior_config import PriorTrainingConfig
    from residual_mppi_gym.pipelines.train_prior import train_prior

    marker = tmp_path / "ran"
    ckpt = tmp_path / "out" / "checkpoints"
    ckpt.mkdir(parents=True)
    _malicious_zip(ckpt / "model_64_steps.zip", marker)
    cfg = PriorTrainingConfig(env_id="Pendulum-v1", total_steps=64, checkpoint_every=64, eval_episodes=1)
    with pytest.raises(UntrustedFileError, match=r"(?s)record\.json.*--trusted"):
        train_prior(cfg, tmp_path / "out")
    (ckpt / "record.json").write_text(json.dumps(seal_json({"format": "residual_mppi_gym.prior_checkpoints/1", "files": {}})))
    with pytest.raises(UntrustedFileError, match="none of its checkpoints"):
        train_prior(cfg, tmp_path / "out")
    listed = {"model_64_steps.zip": "0" * 64}  # listed, but not what the trainer wrote
    (ckpt / "record.json").write_text(json.dumps(seal_json({"format": "residual_mppi_gym.prior_checkpoints/1", "files": listed})))
    with pytest.raises(CorruptFileError, match="does not match"):
        train_prior(cfg, tmp_path / "out")
    assert not marker.exists()


_FORBIDDEN_LOAD = r"""
import sys, json
class Forbidden(BaseException):  # no loader's except clause swallows it (SB3 warns on RuntimeError and goes on)
    pass
armed = []
def hook(event, args):
    if armed and event == "pickle.find_class":
        raise Forbidden(f"unpickling resolved {args}")
sys.addaudithook(hook)
import pickle, cloudpickle, numpy as np, torch
from residual_mppi_gym import assets
from residual_mppi_gym.priors import SB3Prior
def forbidden(*args, **kwargs):
    raise Forbidden("pickle/cloudpickle load called")
real_torch_load = torch.load
def weights_only_load(*args, **kwargs):
    if kwargs.get("weights_only") is not True:
        raise Forbidden(f"torch.load with weights_only={kwargs.get('weights_only')!r}")
    return real_torch_load(*args, **kwargs)
pickle.load = pickle.loads = cloudpickle.load = cloudpickle.loads = forbidden
torch.load = weights_only_load
out = {}
for name in assets.available_priors():
    armed.append(True)
    model = assets.load_prior(name)
    armed.clear()
    prior = model if isinstance(model, SB3Prior) else SB3Prior(model)
    obs = torch.randn(64, prior.observation_space.shape[0], generator=torch.Generator().manual_seed(0)) * 2
    out[name] = prior.mode(obs).tolist()
print(json.dumps(out))
"""


def test_every_shipped_prior_loads_with_unpickling_forbidden_and_acts_as_sb3s_own_load():
    run = subprocess.run([sys.executable, "-c", _FORBIDDEN_LOAD], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-3000:]
    actions = json.loads(run.stdout.strip().splitlines()[-1])
    assert sorted(actions) == assets.available_priors()
    for name, got in actions.items():
        manifest = assets.prior_manifest(name)
        reference = algo_class(manifest["algo"]).load(SHIPPED / name / "model.zip", device="cpu")  # SB3's own (pickled) load
        stats = manifest.get("vec_normalize")
        vec = assets.load_vec_normalize(SHIPPED / name / stats) if stats else None
        prior = SB3Prior(reference, vec_normalize=vec)
        obs = torch.randn(64, prior.observation_space.shape[0], generator=torch.Generator().manual_seed(0)) * 2
        assert torch.equal(torch.tensor(got, dtype=torch.float32), prior.mode(obs)), name
        safe = assets.load_prior(name)
        safe = safe if isinstance(safe, SB3Prior) else SB3Prior(safe)
        actions_ = prior.mode(obs)
        assert torch.equal(safe.log_prob(obs, actions_), prior.log_prob(obs, actions_)), name
        if vec is not None and name not in BORN_NPZ:  # the arrays are the pickle's statistics
            rms = vec.obs_rms
            digest = content_digest([rms.mean, rms.var, float(rms.count), float(vec.clip_obs), float(vec.epsilon)])
            assert digest == PICKLED_STATS[name], name
    assert set(PICKLED_STATS) | BORN_NPZ == {n for n in actions if assets.prior_manifest(n).get("vec_normalize")}


@pytest.fixture
def shipped_copy(tmp_path, monkeypatch):
    """The shipped priors copied to a temporary asset folder that the loaders then read."""
    root = tmp_path / "assets"
    shutil.copytree(SHIPPED, root / "priors")
    monkeypatch.setattr(assets, "ASSETS", root)
    return root / "priors"


def _flip_byte(path: pathlib.Path, at: int) -> None:
    blob = bytearray(path.read_bytes())
    blob[at % len(blob)] ^= 0x01
    path.write_bytes(bytes(blob))


def test_a_tampered_shipped_file_is_refused(shipped_copy):
    assert assets.load_prior("pendulum_sac") is not None  # the copy loads as the shipped prior
    _flip_byte(shipped_copy / "pendulum_sac" / "model.zip", 1000)
    with pytest.raises(CorruptFileError, match=r"model\.zip.*does not match"):
        assets.load_prior("pendulum_sac")
    _flip_byte(shipped_copy / "racetrack_ppo" / "vecnormalize.npz", -100)
    with pytest.raises(CorruptFileError, match=r"vecnormalize\.npz.*does not match"):
        assets.load_prior("racetrack_ppo")
    manifest_path = shipped_copy / "swimmer_ppo" / "manifest.json"
    manifest = json.loads(manifest_path.read_text())
    del manifest["files"]
    manifest_path.write_text(json.dumps(manifest))
    with pytest.raises(CorruptFileError, match=r"manifest\.json: its content does not match its SHA-256"):
        assets.load_prior("swimmer_ppo")  # the manifest is sealed too
    manifest_path.write_text(json.dumps(seal_json({k: v for k, v in manifest.items() if k != "sha256"})))
    with pytest.raises(CorruptFileError, match="records no SHA-256"):
        assets.load_prior("swimmer_ppo")  # resealed by whoever edited it: the files' hashes are still required


def test_a_malicious_zip_in_the_shipped_folder_is_never_unpickled(shipped_copy, tmp_path):
    """Even with matching hashes (whoever can write the assets), the safe loader unpickles nothing."""
    marker = tmp_path / "ran"
    folder = shipped_copy / "pendulum_sac"
    _malicious_zip(folder / "model.zip", marker, source=SHIPPED / "pendulum_sac" / "model.zip")
    manifest = json.loads((folder / "manifest.json").read_text())
    manifest["files"] = file_hashes(folder, ["model.zip"])
    (folder / "manifest.json").write_text(json.dumps(seal_json({k: v for k, v in manifest.items() if k != "sha256"})))
    model = assets.load_prior("pendulum_sac")
    assert not marker.exists()
    obs = torch.zeros(2, 3)
    assert torch.equal(
        SB3Prior(model).mode(obs), SB3Prior(assets.load_prior(path=SHIPPED / "pendulum_sac", trusted=True)).mode(obs)
    )


def test_statistics_npz_carries_its_own_checksum(tmp_path):
    source = SHIPPED / "ant_ppo" / "vecnormalize.npz"
    with np.load(source, allow_pickle=False) as f:
        arrays = {k: f[k] for k in f.files}
    arrays["obs_mean"] = arrays["obs_mean"] + 1.0
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    (tmp_path / "vecnormalize.npz").write_bytes(buffer.getvalue())
    with pytest.raises(CorruptFileError, match="checksum"):
        assets.load_vec_normalize(tmp_path / "vecnormalize.npz")  # an .npz needs no trust, but must be intact
    vec = assets.load_vec_normalize(source)
    assert type(vec).__name__ == "VecNormalize" and not vec.training and not vec.norm_reward
    raw = np.random.default_rng(0).normal(size=(5, 27))
    expected = np.clip((raw - vec.obs_rms.mean) / np.sqrt(vec.obs_rms.var + vec.epsilon), -vec.clip_obs, vec.clip_obs)
    np.testing.assert_allclose(vec.normalize_obs(raw), expected, rtol=1e-6)  # SB3 returns float32


def test_plain_policy_kwargs_name_allowlisted_classes_only():
    plain = allowlists.policy_kwargs_to_plain({"net_arch": (64, 64), "activation_fn": torch.nn.Tanh})
    assert plain == {"net_arch": [64, 64], "activation_fn": "torch.nn.Tanh"}
    assert allowlists.policy_kwargs_from_plain(plain)["activation_fn"] is torch.nn.Tanh
    with pytest.raises(ValueError, match="not one of the classes"):
        allowlists.policy_kwargs_to_plain({"activation_fn": torch.nn.Bilinear})
    with pytest.raises(CorruptFileError, match="not one of"):
        allowlists.policy_kwargs_from_plain({"activation_fn": "os.system"})
