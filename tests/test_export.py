"""teleop export: recordings -> a Minari dataset that loads, recovers its environment and replays."""

from __future__ import annotations

import functools
from pathlib import Path

import minari
import numpy as np
import pytest

from teleop.cli import main
from teleop.export import OUTCOME_CODES, ExportConfig, export
from teleop.headless import RunConfig, run
from teleop.recording import read_recording
from teleop.recording import session as recording_session
from teleop.recording.session import start_recording, stop_recording
from teleop.session import SessionConfig
from teleop.tasks.peg import PegConfig, peg_session


@pytest.fixture(scope="module")
def recordings(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """Two recordings: ``teleop run --record`` of 3 scripted trials on random slots, and 3 trials of
    the fresh actor alone (timeouts) with a 3-s limit, changed to 2 s during the second trial
    (so from the third on, as the task applies a limit at its next reset)."""
    d = tmp_path_factory.mktemp("export")
    a, b = d / "scripted.mcap", d / "alone.mcap"
    with pytest.MonkeyPatch.context() as mp:
        # Chunks of 16 kB rather than the flush timer's: where a cut at 70 % falls must not depend on
        # how fast the machine ran the trials (an idle one wrote them all in one timed chunk).
        mp.setattr(recording_session, "Recorder", functools.partial(recording_session.Recorder, chunk_size=16 << 10))
        run(RunConfig(session=SessionConfig(slot="random", seed=1), trials=3, record=a), progress=False)
    s = peg_session(SessionConfig(slot="upper", seed=2), task_config=PegConfig(max_time=3.0), visual=False)
    start_recording(s, b)
    s.run_trial()
    s.update(max_time=2.0)
    s.run_trial()
    s.run_trial()
    stop_recording(s)
    assert [r.time_s for r in s.results] == pytest.approx([3.0, 3.0, 2.0])
    return a, b


def _load(root: Path, dataset_id: str, monkeypatch: pytest.MonkeyPatch) -> minari.MinariDataset:
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    return minari.load_dataset(dataset_id)


def _replay(env, ds: minari.MinariDataset) -> list[tuple[bool, bool, list[bool], list[bool], float]]:
    """Each episode stepped again in ``env`` from its reset options: (observations equal, rewards
    equal, terminated flags, truncated flags, return)."""
    out = []
    metas = list(ds.storage.get_episode_metadata(ds.episode_indices))
    for ep, meta in zip(ds.iterate_episodes(), metas):
        obs, _ = env.reset(options=meta["options"])
        got, rewards, terms, truncs = [obs], [], [], []
        for a in ep.actions:
            obs, r, term, trunc, _ = env.step(a)
            got.append(obs)
            rewards.append(r)
            terms.append(term)
            truncs.append(trunc)
        out.append((np.array_equal(np.array(got), ep.observations), np.array_equal(rewards, ep.rewards),
                    terms, truncs, float(np.sum(ep.rewards))))
    return out


def test_export_round_trip_replays_every_episode_exactly(recordings, tmp_path, monkeypatch, capsys) -> None:
    a, b = recordings
    code = main(["export", str(a), str(b), "--minari", "teleop/peg/mixed-v0", "--out", str(tmp_path)])
    out = capsys.readouterr()
    assert code == 0, out.err
    assert "exported 6 episodes" in out.out and "3 success" in out.out and "3 timeout" in out.out
    ds = _load(tmp_path, "teleop/peg/mixed-v0", monkeypatch)
    assert ds.total_episodes == 6
    env = ds.recover_environment()
    assert env.spec.id == "teleop/PegInsertion-v0" and env.spec.kwargs["max_time"] == 30.0
    replayed = _replay(env, ds)
    assert all(same_obs and same_r for same_obs, same_r, *_ in replayed)
    for ep, (_, _, terms, truncs, ret) in zip(ds.iterate_episodes(), replayed):
        # What the environment said at each step is what the dataset says.
        assert terms == list(ep.terminations) and truncs == list(ep.truncations)
        assert (terms[-1] or truncs[-1]) and not any(terms[:-1] + truncs[:-1])
    # The per-trial returns are the session's.
    ends = [m.data for m in read_recording(a).events if m.data.get("kind") == "trial_end"]
    ends += [m.data for m in read_recording(b).events if m.data.get("kind") == "trial_end"]
    assert [r[4] for r in replayed] == [e["return_"] for e in ends]


def test_infos_carry_the_supervisor_the_actor_and_k(recordings, tmp_path, monkeypatch) -> None:
    a, b = recordings
    export(ExportConfig(files=(a, b), dataset_id="teleop/peg/infos-v0", out=tmp_path))
    ds = _load(tmp_path, "teleop/peg/infos-v0", monkeypatch)
    eps = list(ds.iterate_episodes())
    metas = list(ds.storage.get_episode_metadata(ds.episode_indices))
    scripted, alone = eps[0], eps[3]
    n = len(scripted.actions)
    inf = scripted.infos
    assert inf["supervisor_action"].shape == (n + 1, 3) and inf["supervisor_active"][:n].all()
    assert np.isnan(inf["supervisor_action"][n]).all() and not inf["supervisor_active"][n]
    # k = 0 at first (the histogram is empty): a = aS, exactly.
    assert inf["k"][0] == 0.0 and np.array_equal(scripted.actions[0], inf["supervisor_action"][0])
    assert list(inf["outcome"][:n]) == [-1] * n and OUTCOME_CODES[inf["outcome"][n]] == "success"
    # Unsupervised: "none" is NaN and inactive; k = 1 and a = aA + aE.
    assert not alone.infos["supervisor_active"].any() and np.isnan(alone.infos["supervisor_action"]).all()
    assert (alone.infos["k"][:-1] == 1.0).all()
    assert OUTCOME_CODES[alone.infos["outcome"][-1]] == "timeout"
    assert [m["options"]["max_time"] for m in metas] == [30.0] * 3 + [3.0, 3.0, 2.0]
    assert [len(e.actions) for e in eps[3:]] == [60, 60, 40]
    assert metas[3]["options"]["slot"] == "upper"
    assert [m["options"]["slot"] for m in metas[:3]] == [e.data["slot"] for e in read_recording(a).events
                                                          if e.data.get("kind") == "trial_end"]


def test_a_cut_off_recording_exports_its_whole_trials_and_names_the_dropped(recordings, tmp_path, monkeypatch,
                                                                            capsys) -> None:
    a, _ = recordings
    data = a.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.7)])
    code = main(["export", str(cut), "--minari", "cut-v0", "--out", str(tmp_path / "ds")])
    out = capsys.readouterr()
    assert code == 1  # done, but incomplete
    ds = _load(tmp_path / "ds", "cut-v0", monkeypatch)
    kept = ds.total_episodes
    assert 1 <= kept < 3 and f"exported {kept} episode" in out.out
    # The trial the cut went through is named; the ones after it left nothing to name.
    assert f"trial {kept + 1} left out (cut off with the file)" in out.err and "was cut off" in out.err
    assert all(o and r for o, r, *_ in _replay(ds.recover_environment(), ds))


def test_a_trial_the_recording_began_in_is_dropped(tmp_path, monkeypatch, capsys) -> None:
    from teleop.supervisors import ScriptedSupervisor

    s = peg_session(SessionConfig(slot="middle", seed=4), visual=False)
    s.set_supervisor(ScriptedSupervisor(s.task.geometry, s.task.sim.config))
    for _ in range(30):
        s.step()
    path = start_recording(s, tmp_path / "mid.mcap")
    s.run_trial()
    s.run_trial()
    for _ in range(5):
        s.step()
    stop_recording(s)
    assert main(["export", str(path), "--minari", "mid-v0", "--out", str(tmp_path)]) == 0
    err = capsys.readouterr().err
    assert "trial 1 left out (the recording began during it)" in err
    assert "trial 3 left out (still running when the recording stopped)" in err
    ds = _load(tmp_path, "mid-v0", monkeypatch)
    assert ds.total_episodes == 1
    assert all(o and r for o, r, *_ in _replay(ds.recover_environment(), ds))


def test_bad_input_is_one_line_and_exit_2(recordings, tmp_path, capsys) -> None:
    a, _ = recordings
    text = tmp_path / "notes.txt"
    text.write_text("not a recording\n")
    assert main(["export", str(a), "--minari", "ok-v0", "--out", str(tmp_path)]) == 0
    capsys.readouterr()
    cases = [
        (["export", str(text), "--minari", "x-v0", "--out", str(tmp_path)], "not an MCAP recording"),
        (["export", str(tmp_path / "missing.mcap"), "--minari", "x-v0"], "no such file"),
        (["export", str(a), "--minari", "no version", "--out", str(tmp_path)], "bad dataset id"),
        (["export", str(a), "--minari", "ok-v0", "--out", str(tmp_path)], "exists already"),
        (["export", str(a), "--out", str(tmp_path)], "--minari"),
        (["export", str(a), "--minari", "y-v0", "--out", str(text)], "it is a file"),
    ]
    for argv, words in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert words in err and "\n" not in err and "Traceback" not in err, err
    assert not (tmp_path / "x-v0").exists() and not (tmp_path / "y-v0").exists()


def test_a_browser_rule_session_round_trips(tmp_path, monkeypatch, capsys) -> None:
    """The browser's rules (trials wait for the person, a drag takes over, the actor drives
    released), played by the scripted hand of ``teleop figure4`` on the mouse inbox."""
    from teleop.figure4.reproduction import Figure4Config, Reproduction

    rep = Reproduction(Figure4Config(training_trials=2, demo_trials=1, scenario_trials=1, seed=0))
    path = start_recording(rep.session, tmp_path / "person.mcap")
    rep.run()
    stop_recording(rep.session)
    assert main(["export", str(path), "--minari", "person-v0", "--out", str(tmp_path)]) == 0
    capsys.readouterr()
    ds = _load(tmp_path, "person-v0", monkeypatch)
    assert ds.total_episodes >= 3
    eps = list(ds.iterate_episodes())
    # The person drove the demonstration; later the actor drove most steps, released.
    assert eps[0].infos["supervisor_active"][:-1].mean() > 0.9
    assert eps[-1].infos["supervisor_active"][:-1].mean() < 0.5
    assert all(o and r for o, r, *_ in _replay(ds.recover_environment(), ds))


def test_a_time_limit_counts_from_the_next_reset_and_the_last_change_wins() -> None:
    from types import SimpleNamespace

    from teleop.export import _trial_limits

    ev = [{"kind": "trial_start", "trial": 1}, {"kind": "settings", "max_time": 5.0},
          {"kind": "trial_start", "trial": 2}, {"kind": "settings", "max_time": 9.0},
          {"kind": "settings", "max_time": 5.0}, {"kind": "trial_start", "trial": 3},
          {"kind": "note", "setting": "max_time", "value": 7.0}, {"kind": "trial_start", "trial": 4}]
    assert _trial_limits(SimpleNamespace(events=ev), 30.0) == {1: 30.0, 2: 5.0, 3: 5.0, 4: 7.0}
