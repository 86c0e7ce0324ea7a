"""The results store: schema, WAL, transactions, atomic claims, reclaiming dead workers' runs."""

import os
import subprocess
import sys
import threading
import time

import pytest

from reciperl.experiments.backends import curve_summary
from reciperl.experiments.store import HOST, Heartbeat, Store, pid_alive


def row(i, **kw):
    return {"run_id": f"r{i}", "env": "CartPole-v1", "seed": i, "draw": 0, "base": "ppo",
            "overrides": {"lr.lr": 1e-3}, "cell": {"lr.lr": 1e-3}, "toggles": {"x": bool(i % 2)},
            "recipe_hash": "h", "recipe_yaml": "name: ppo\n", "steps": 512, "eval_episodes": 2, **kw}


RESULT = {"score_mean": 10.0, "score_std": 1.0, "score_episodes": 2, "curve": {"final": 9.0}, "wall_time": 0.5,
          "run_dir": "/x", "resumed_from": 0}


@pytest.fixture
def store(tmp_path):
    s = Store(tmp_path / "results.sqlite")
    yield s
    s.close()


def dead_pid():
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_schema_wal_and_idempotent_insert(store):
    assert store.journal_mode == "wal"
    assert store.add_runs([row(i) for i in range(3)]) == 3
    assert store.add_runs([row(i) for i in range(5)]) == 2  # existing runs are left alone
    r = store.get("r1")
    assert r["status"] == "pending" and r["attempts"] == 0 and r["completions"] == 0 and r["created_at"] > 0
    assert r["overrides"] == {"lr.lr": 1e-3} and r["toggles"] == {"x": True}
    assert store.counts() == {"pending": 5, "running": 0, "done": 0, "failed": 0}
    assert [x["run_id"] for x in store.rows(["r4", "r0"])] == ["r4", "r0"]
    store.set_meta(scale=0.5, name="t")
    assert store.get_meta("scale") == 0.5 and store.get_meta("missing", 7) == 7


def test_transactions_roll_back(store, tmp_path):
    store.add_runs([row(0)])
    with pytest.raises(RuntimeError):
        with store.transaction() as c:
            c.execute("UPDATE runs SET status = 'done' WHERE run_id = 'r0'")
            c.execute("INSERT INTO meta (key, value) VALUES ('k', '1')")
            raise RuntimeError("crash mid-transaction")
    assert store.get("r0")["status"] == "pending" and store.get_meta("k") is None
    # a second connection never sees half a transaction
    other = Store(tmp_path / "results.sqlite")
    with store.transaction() as c:
        c.execute("UPDATE runs SET attempts = 5 WHERE run_id = 'r0'")
        assert other.get("r0")["attempts"] == 0
    assert other.get("r0")["attempts"] == 5
    other.close()


def test_claim_done_exactly_once(store):
    store.add_runs([row(0)])
    tok = store.claim("r0")
    assert tok and store.get("r0")["status"] == "running" and store.get("r0")["attempts"] == 1
    assert store.get("r0")["worker_host"] == HOST
    assert store.claim("r0") is None  # held by a live worker (this process)
    assert not store.mark_done("r0", "not-the-claim", RESULT)
    assert store.mark_done("r0", tok, RESULT)
    assert not store.mark_done("r0", tok, RESULT)  # never recorded twice
    r = store.get("r0")
    assert r["status"] == "done" and r["completions"] == 1 and r["score_mean"] == 10.0 and r["curve"] == {"final": 9.0}
    assert r["finished_at"] >= r["started_at"]
    assert store.claim("r0") is None and store.claim("r0", retry_failed=True) is None
    with pytest.raises(KeyError):
        store.claim("nope")


def test_failed_runs_are_retried_only_when_asked(store):
    store.add_runs([row(0)])
    tok = store.claim("r0")
    assert store.mark_failed("r0", tok, "DivergenceError: boom")
    assert store.get("r0")["status"] == "failed" and "boom" in store.get("r0")["error"]
    assert store.claim("r0") is None
    assert store.reset_failed(["r0"]) == 1
    tok = store.claim("r0")
    assert tok and store.get("r0")["attempts"] == 2 and store.get("r0")["error"] is None


def test_concurrent_claims_hand_each_run_to_one_worker(tmp_path):
    path = tmp_path / "results.sqlite"
    with Store(path) as s:
        s.add_runs([row(i) for i in range(40)])
    won: list[tuple[int, str]] = []
    lock = threading.Lock()
    start = threading.Barrier(6)

    def worker(k):
        st = Store(path)  # each worker its own connection
        start.wait()
        for i in range(40):
            tok = st.claim(f"r{i}")
            if tok:
                with lock:
                    won.append((i, tok))
                assert st.mark_done(f"r{i}", tok, RESULT)
        st.close()

    threads = [threading.Thread(target=worker, args=(k,)) for k in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(i for i, _ in won) == list(range(40))
    with Store(path) as s:
        assert all(r["status"] == "done" and r["completions"] == 1 and r["attempts"] == 1 for r in s.rows())


def test_runs_of_dead_or_silent_workers_are_reclaimed(tmp_path):
    s = Store(tmp_path / "results.sqlite", stale_after=0.3)
    s.add_runs([row(0), row(1)])
    pid = dead_pid()
    assert not pid_alive(pid) and pid_alive(os.getpid())
    old = s.claim("r0", pid=pid)
    assert s.reclaimable(s.get("r0"))
    new = s.claim("r0")
    assert new and new != old and s.get("r0")["attempts"] == 2
    assert not s.mark_done("r0", old, RESULT)  # the dead claim can never record a result
    assert s.mark_done("r0", new, RESULT)
    # another host: only the heartbeat tells; a fresh one keeps the claim, a stale one frees it
    tok = s.claim("r1", host="elsewhere", pid=1)
    assert s.claim("r1") is None
    time.sleep(0.35)
    assert s.heartbeat("r1", tok)
    assert s.claim("r1") is None
    time.sleep(0.35)
    assert s.reclaimable(s.get("r1")) and s.claim("r1") is not None
    assert not s.heartbeat("r1", tok)  # the old claim is gone
    s.close()


def test_heartbeat_thread(tmp_path):
    path = tmp_path / "results.sqlite"
    s = Store(path)
    s.add_runs([row(0)])
    tok = s.claim("r0")
    t0 = s.get("r0")["heartbeat_at"]
    beat = Heartbeat(path, {"r0": tok}, interval=0.05)
    time.sleep(0.3)
    beat.stop()
    assert s.get("r0")["heartbeat_at"] > t0
    s.close()


def test_curve_summary(tmp_path):
    p = tmp_path / "metrics.csv"
    p.write_text("global_step,charts/episodic_return,eval/mean_return\n100,10,\n200,30,\n300,20,\n300,,25\n")
    c = curve_summary(p)
    assert c["points"] == 3 and c["final"] == 20 and c["best"] == 30 and c["first"] == 10 and c["final_step"] == 300
    assert c["auc"] == pytest.approx(((10 + 30) / 2 * 100 + (30 + 20) / 2 * 100) / 200)
    assert curve_summary(tmp_path / "none.csv") == {}


# ------------------------------------------------------------------------------- a damaged results.sqlite
def _damage(tmp_path, kind):
    import sqlite3

    path = tmp_path / "results.sqlite"
    if kind == "text":
        path.write_text("these are my notes\n")
    elif kind == "directory":
        path.mkdir()
    elif kind in ("foreign", "no_runs", "columns"):
        con = sqlite3.connect(path)
        con.execute({"foreign": "CREATE TABLE other (x)", "no_runs": "CREATE TABLE meta (key TEXT, value TEXT)",
                     "columns": "CREATE TABLE meta (key TEXT, value TEXT)"}[kind])
        if kind == "columns":
            con.execute("CREATE TABLE runs (run_id TEXT PRIMARY KEY, env TEXT)")
        con.commit()
        con.close()
    elif kind == "truncated":
        with Store(path) as s:
            s.add_runs([row(i, recipe_yaml="x" * 2000) for i in range(20)])
        data = path.read_bytes()
        for extra in (path.with_name(path.name + "-wal"), path.with_name(path.name + "-shm")):
            extra.unlink(missing_ok=True)
        path.write_bytes(data[:4096 + 100])  # the header page, then a cut
    return path


DAMAGE = [("text", "is damaged or not a reciperl results database (file is not a database)"),
          ("directory", "is a directory, not a SQLite file"),
          ("foreign", "is not a complete reciperl results database (it holds the tables other)"),
          ("no_runs", "misses its table runs"),
          ("columns", "has a runs table without the column(s) attempts, base, cell, claim, completions and"),
          ("truncated", "is damaged or not a reciperl results database")]


@pytest.mark.parametrize("kind, words", DAMAGE, ids=[k for k, _ in DAMAGE])
def test_damaged_store_is_one_clear_error_naming_the_file_and_the_fix(tmp_path, kind, words):
    from reciperl.experiments.store import StoreError

    path = _damage(tmp_path, kind)
    with pytest.raises(StoreError) as e:
        with Store(path) as s:
            s.rows()  # a cut database may open and fail on its first read
    msg = str(e.value)
    assert msg.startswith(f"sweep store {path}") and words in msg, msg
    assert f"mv {path} {path}.bad" in msg and "reciperl sweep run" in msg


def test_empty_file_becomes_a_store(tmp_path):
    (tmp_path / "results.sqlite").write_bytes(b"")
    with Store(tmp_path / "results.sqlite") as s:
        assert s.add_runs([row(0)]) == 1


def test_cli_sweep_status_on_a_damaged_store(tmp_path, capsys):
    from reciperl.cli import main

    spec = tmp_path / "tiny.yaml"
    spec.write_text("name: tiny\nbase: ppo\nenvs: [CartPole-v1]\nseeds: 1\nsteps: 512\n"
                    "overrides: {rollout.num_envs: 2, rollout.steps_per_env: 64}\n")
    (tmp_path / "sweeps" / "tiny").mkdir(parents=True)
    db = tmp_path / "sweeps" / "tiny" / "results.sqlite"
    db.write_text("not a database\n")
    for action in ("status", "resume"):
        assert main(["sweep", action, str(spec), "--sweeps-dir", str(tmp_path / "sweeps")]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith(f"error: sweep store {db} is damaged") and "\n" not in err
