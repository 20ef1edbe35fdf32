"""Files a user's disk, a crash or an attacker damaged: actor files, trainers' checkpoints and
data, RLlib module states, a result set on --resume. Each is refused in one line naming the
file before anything is built, allocated or run — never loaded as weights, never a traceback
after the work is done."""

import collections
import csv
import io
import pickle
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest

from baselines.learned import RLLIB_MODULE_STATE, read_rllib_weights

ROOT = Path(__file__).resolve().parents[1]


# --- RLlib module states (numpy only: no Ray needed) -------------------------------------------


class _Array:
    """Pickles as numpy's array constructor with a chosen (possibly lying) state."""

    def __init__(self, shape, dtype, data, via="reconstruct"):
        self.shape, self.dtype, self.data, self.via = shape, np.dtype(dtype), data, via

    def __reduce__(self):
        # numpy's own constructors, whatever module this numpy keeps them in (numpy.core or numpy._core)
        if self.via == "frombuffer":  # pickle protocol 5's form
            return (np.arange(2.0).__reduce_ex__(5)[0], (self.data, self.dtype, self.shape, "C"))
        return (np.arange(2.0).__reduce__()[0], (np.ndarray, (0,), b"b"),
                (1, self.shape, self.dtype, False, self.data))


def _module_state(tmp_path, content, protocol=4) -> Path:
    checkpoint = tmp_path / "checkpoint"
    path = checkpoint / RLLIB_MODULE_STATE
    path.parent.mkdir(parents=True)
    path.write_bytes(pickle.dumps(content, protocol=protocol))
    return checkpoint


@pytest.mark.parametrize("protocol", [4, 5])
def test_an_rllib_module_state_of_arrays_reads_back(tmp_path, protocol):
    weights = collections.OrderedDict(w=np.arange(12, dtype=np.float32).reshape(3, 4), b=np.ones(3))
    state = read_rllib_weights(_module_state(tmp_path, weights, protocol))
    assert list(state) == ["w", "b"] and all(np.array_equal(state[k], weights[k]) for k in weights)
    assert state["w"].dtype == np.float32 and state["w"].flags.writeable


@pytest.mark.parametrize("array, message", [
    (_Array((10**12,), "int8", b"\0" * 8), "with 8 bytes of data"),            # claims 1 TB
    (_Array((2 * 10**9,), "float64", b""), "with 0 bytes of data"),             # 16 GB from nothing
    (_Array((2,), "O", [1, 2]), "only real numbers are read"),                  # object arrays
    (_Array((3,), "complex64", b"\0" * 24), "only real numbers are read"),
    (_Array((2,), "float32", "abcdefgh"), "not bytes"),
    (_Array((-1,), "float32", b""), "of shape (-1,)"),
    (_Array((10**12,), "int8", b"\0" * 8, via="frombuffer"), "with 8 bytes of data"),
    (_Array((2,), "float32", np.array([np.nan, 1], np.float32).tobytes()), "non-finite"),
])
def test_a_lying_rllib_module_state_is_refused_before_anything_is_allocated(tmp_path, array, message):
    with pytest.raises(ValueError, match="is not an RLlib module state we can load") as err:
        read_rllib_weights(_module_state(tmp_path, collections.OrderedDict(w=array), 5))
    assert message in str(err.value) and "\n" not in str(err.value)


def test_one_block_of_data_named_many_times_cannot_grow_past_the_file(tmp_path):
    """Pickle's memo lets a file name one block of bytes many times: the arrays made from it
    may not take more bytes in all than the file holds."""
    block = b"\0" * (1 << 20)
    content = collections.OrderedDict((f"w{k}", _Array((1 << 18,), "float32", block)) for k in range(64))
    with pytest.raises(ValueError, match="more bytes than the file holds"):
        read_rllib_weights(_module_state(tmp_path, content))


# --- actor files ---------------------------------------------------------------------------------

torch = pytest.importorskip("torch")

from baselines import actor as actor_module  # noqa: E402
from baselines.actor import load_actor, make_actor, save_actor  # noqa: E402


def _actor_file(tmp_path, **changes) -> Path:
    path = tmp_path / "a.pt"
    data = {"format": "gt-tracking-actor/1", "observation_size": 4, "n_actions": 3, "hidden": [8],
            "state_dict": make_actor(4, (8,)).state_dict(), "meta": {}}
    torch.save({**data, **changes}, path)
    return path


def _member_data_offset(path: Path, name_end: str) -> tuple[int, int]:
    """(offset, size) of the stored bytes of the zip member whose name ends with `name_end`."""
    with zipfile.ZipFile(path) as archive:
        info = next(i for i in archive.infolist() if i.filename.endswith(name_end))
    raw = path.read_bytes()
    header = info.header_offset
    name_len, extra_len = int.from_bytes(raw[header + 26:header + 28], "little"), int.from_bytes(
        raw[header + 28:header + 30], "little")
    return header + 30 + name_len + extra_len, info.compress_size


def test_an_actor_file_with_damaged_weights_is_refused(tmp_path):
    """200 bytes of *finite* float32 garbage inside the weights: torch's reader checks no CRC
    and would load them as the actor's weights."""
    path = save_actor(tmp_path / "a.pt", make_actor(29, (64,)), (64,), {"n_robots": 3})
    offset, size = _member_data_offset(path, "data/0")  # the first layer's weights, 29 * 64 floats
    assert size >= 400
    raw = bytearray(path.read_bytes())
    raw[offset + 100:offset + 300] = np.random.default_rng(0).standard_normal(50).astype(np.float32).tobytes()
    path.write_bytes(bytes(raw))
    with pytest.raises(ValueError, match="fails its CRC check"):
        load_actor(path)


@pytest.mark.parametrize("bad, message", [
    (float("nan"), "non-finite"), (float("inf"), "non-finite"), ("int", "not a floating-point type"),
])
def test_an_actor_file_with_weights_that_are_not_finite_floats_is_refused(tmp_path, bad, message):
    state = make_actor(4, (8,)).state_dict()
    if bad == "int":
        state["0.weight"] = torch.zeros((8, 4), dtype=torch.int64)
    else:
        state["2.bias"][1] = bad
    with pytest.raises(ValueError, match=message):
        load_actor(_actor_file(tmp_path, state_dict=state))


def test_an_actor_header_its_tensors_do_not_match_is_refused_before_the_network_is_built(tmp_path, monkeypatch):
    """A small file claiming hidden layers of 16,000 (two of them: a 1.2 GB network): the
    header is checked against the tensors first, so nothing that big is ever built."""
    def no_build(*args, **kwargs):
        raise AssertionError("the network was built before its header was checked")

    monkeypatch.setattr(actor_module, "make_actor", no_build)
    with pytest.raises(ValueError, match=r"its weights are \['0.bias', .*'2.weight'\], not the \[.*'4.weight'\]"):
        load_actor(_actor_file(tmp_path, hidden=[16000, 16000]))
    with pytest.raises(ValueError, match=r"its weight 0.weight has shape \(8, 4\), its header says \(16000, 4\)"):
        load_actor(_actor_file(tmp_path, hidden=[16000]))
    with pytest.raises(ValueError, match="not the"):
        load_actor(_actor_file(tmp_path, state_dict={}))
    for field, value in (("observation_size", -3), ("hidden", [8, 0]), ("hidden", "8"), ("observation_size", True)):
        with pytest.raises(ValueError, match=f"its {field.split('_')[0]}"):
            load_actor(_actor_file(tmp_path, **{field: value}))


def test_a_torch_file_claiming_more_than_it_may_unpack_is_refused(tmp_path, monkeypatch):
    monkeypatch.setattr(actor_module, "MAX_UNPACKED_BYTES", 100)
    with pytest.raises(ValueError, match="claims .* bytes unpacked"):
        load_actor(_actor_file(tmp_path))


def test_a_file_that_is_no_zip_is_one_line(tmp_path):
    path = tmp_path / "a.pt"
    path.write_bytes(b"not a torch file at all")
    with pytest.raises(ValueError, match="not a torch file"):
        load_actor(path)


# --- a result set on --resume --------------------------------------------------------------------

from gt_tracking_harness.evaluation import EvaluationConfig, ResultSetError, run_evaluation  # noqa: E402
from gt_tracking_env import EnvConfig  # noqa: E402


@pytest.fixture(scope="module")
def result_set(tmp_path_factory):
    cfg = EvaluationConfig(out=tmp_path_factory.mktemp("results"), policies=("straight", "nash"), seeds=(0,),
                           env=EnvConfig(max_cycles=60), workers=1, figures=False, progress=False)
    run_evaluation(cfg)
    return cfg


def _copy(cfg, tmp_path):
    import dataclasses

    shutil.copytree(cfg.out, tmp_path / "r")
    return dataclasses.replace(cfg, out=tmp_path / "r", resume=True)


def _truncate_last_row(path):
    text = path.read_text()
    path.write_text(text[:text.rstrip("\n").rindex(",") - 3])


def _non_numeric_cell(path):
    rows = list(csv.DictReader(open(path)))
    rows[1]["i_max_mean"] = "abc"
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


@pytest.mark.parametrize("damage, message", [
    (lambda out: (out / "result_set.json").write_text('{"env": '), "result_set.json' is not readable"),
    (lambda out: (out / "result_set.json").write_text("[1, 2]"), "it holds a list"),
    (lambda out: (out / "result_set.json").write_bytes(b"\xff\xfe{"), "is not readable"),
    (lambda out: _truncate_last_row(out / "metrics.csv"), "line 5: column"),
    (lambda out: _non_numeric_cell(out / "metrics.csv"), "line 3: column 'i_max_mean' holds 'abc', not a float"),
    (lambda out: (out / "metrics.csv").write_text((out / "metrics.csv").read_text() + "1,2,3\n"), "line 6: column"),
])
def test_a_damaged_result_set_is_refused_on_resume_before_anything_runs(result_set, tmp_path, damage, message):
    cfg = _copy(result_set, tmp_path)
    damage(cfg.out)
    before = {p.name: p.read_bytes() for p in cfg.out.iterdir() if p.is_file()}
    with pytest.raises(ResultSetError, match="--resume") as err:
        run_evaluation(cfg)
    assert message in str(err.value) and "\n" not in str(err.value)
    assert {p.name: p.read_bytes() for p in cfg.out.iterdir() if p.is_file()} == before, "a refused resume changed files"


@pytest.mark.parametrize("damage", ["bytes", "missing"])
def test_a_damaged_trace_makes_its_canonical_episode_run_again(result_set, tmp_path, capsys, damage):
    """The traces are the figures' data (noise-free canonical episodes): a damaged or missing
    one is said in one line and its episode runs again, to the same row."""
    from gt_tracking_harness.files import load_traces, read_metrics_csv, trace_file

    cfg = _copy(result_set, tmp_path)
    path = trace_file(cfg.out, "nash")
    if damage == "bytes":
        raw = bytearray(path.read_bytes())
        raw[len(raw) // 2:len(raw) // 2 + 64] = bytes(64)
        path.write_bytes(bytes(raw))
    else:
        path.unlink()
    rows_before = read_metrics_csv(cfg.out / "metrics.csv")
    run_evaluation(cfg)
    err = capsys.readouterr().err
    assert f"{'is damaged' if damage == 'bytes' else 'is missing'}" in err and "canonical episode of 'nash' runs again" in err
    rows_after = read_metrics_csv(cfg.out / "metrics.csv")
    same = [{k: v for k, v in r.items() if k != "decision_time_ms"} for r in rows_before]
    assert sorted(same, key=str) == sorted(({k: v for k, v in r.items() if k != "decision_time_ms"}
                                            for r in rows_after), key=str)
    assert load_traces(path)["positions"].shape[0] == 60


# --- trainers' checkpoints and data on --resume ----------------------------------------------------

from test_actor_training import TINY_IMITATION, TINY_MAPPO, imitation, mappo  # noqa: E402


@pytest.fixture(scope="module")
def imitation_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("imitation") / "run"
    assert imitation.main(["--out", str(out), "--rounds", "1", *TINY_IMITATION]) == 0
    return out


@pytest.fixture(scope="module")
def mappo_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("mappo") / "run"
    assert mappo.main(["--out", str(out), "--kl-coef", "0", "--total-timesteps", "384", *TINY_MAPPO]) == 0
    return out


def _random_bytes_inside(path, n=64):
    raw = bytearray(path.read_bytes())
    raw[len(raw) // 2:len(raw) // 2 + n] = np.random.default_rng(1).integers(0, 256, n, dtype=np.uint8).tobytes()
    path.write_bytes(bytes(raw))


def _nan_actor_checkpoint(path):
    state = torch.load(path, weights_only=True)
    next(iter(state["actor"].values()))[0] = float("nan")
    torch.save(state, path)


def _checkpoint_without(path, key):
    state = torch.load(path, weights_only=True)
    del state[key]
    torch.save(state, path)


def _another_shape(path):
    state = torch.load(path, weights_only=True)
    state["actor"]["0.bias"] = torch.zeros(5)
    torch.save(state, path)


def _assert_resume_refused(main, run, argv, damage, message, tmp_path, capsys):
    """A copy of `run` damaged by `damage`, then `main(--resume ...)`: exit 2, one line holding
    `message`, args.json untouched."""
    out = tmp_path / "run"
    shutil.copytree(run, out)
    damage(out)
    before = (out / "args.json").read_bytes()
    with pytest.raises(SystemExit) as exit_:
        main(["--out", str(out), "--resume", *argv, "--no-progress"])
    err = capsys.readouterr().err.strip()
    assert exit_.value.code == 2 and message in err and len(err.splitlines()) == 1, err
    assert (out / "args.json").read_bytes() == before


@pytest.mark.slow
@pytest.mark.parametrize("damage, message", [
    (lambda out: _random_bytes_inside(out / "checkpoint.pt"), "fails its CRC check"),
    (lambda out: _nan_actor_checkpoint(out / "checkpoint.pt"), "actor.0.weight holds non-finite values"),
    (lambda out: _checkpoint_without(out / "checkpoint.pt", "optimizer"), "not the ['actor', 'optimizer'"),
    (lambda out: _another_shape(out / "checkpoint.pt"), "the actor in"),
    (lambda out: (out / "checkpoint.pt").write_bytes(b""), "not a torch file"),
    (lambda out: _random_bytes_inside(out / "data" / "round_000.npz"), "round_000.npz' is damaged"),
    (lambda out: (out / "data" / "round_000.npz").unlink(), "round_000.npz' is missing"),
    (lambda out: np.savez(out / "data" / "round_000.npz", observations=np.zeros((3, 29), np.float32),
                          labels=np.array([0, 1, 7])), "not one turn rate 0..2"),
    (lambda out: np.savez(out / "data" / "round_000.npz", observations=np.full((1, 29), np.nan, np.float32),
                          labels=np.array([0])), "non-finite"),
])
def test_a_damaged_imitation_run_is_refused_on_resume_in_one_line(imitation_run, tmp_path, capsys, damage, message):
    _assert_resume_refused(imitation.main, imitation_run, ["--rounds", "2"], damage, message, tmp_path, capsys)


@pytest.mark.slow
@pytest.mark.parametrize("damage, message", [
    (lambda out: _random_bytes_inside(out / "checkpoint.pt"), "fails its CRC check"),
    (lambda out: _nan_actor_checkpoint(out / "checkpoint.pt"), "non-finite"),
    (lambda out: _checkpoint_without(out / "checkpoint.pt", "value_norm"), "'value_norm'"),
    (lambda out: _another_shape(out / "checkpoint.pt"), "the actor in"),
])
def test_a_damaged_mappo_checkpoint_is_refused_on_resume_in_one_line(mappo_run, tmp_path, capsys, damage, message):
    _assert_resume_refused(mappo.main, mappo_run, ["--total-timesteps", "768"], damage, message, tmp_path, capsys)


def test_a_ppo_zip_with_nan_weights_is_refused(tmp_path):
    """The shipped SB3 model with one weight set to NaN (the zip rewritten whole, its CRCs
    right): refused in one line, not evaluated as a policy that always turns one way."""
    pytest.importorskip("stable_baselines3")
    from baselines.learned import LearnedPolicy

    source, path = ROOT / "baselines" / "models" / "ppo_n3.zip", tmp_path / "nan.zip"
    with zipfile.ZipFile(source) as old, zipfile.ZipFile(path, "w") as new:
        for info in old.infolist():
            raw = old.read(info)
            if info.filename == "policy.pth":
                weights = torch.load(io.BytesIO(raw), weights_only=True)
                next(iter(weights.values())).view(-1)[0] = float("nan")
                buffer = io.BytesIO()
                torch.save(weights, buffer)
                raw = buffer.getvalue()
            new.writestr(info, raw)
    with pytest.raises(ValueError, match="is not a Stable-Baselines3 PPO zip we can load: weight.* non-finite"):
        LearnedPolicy.load(path)
