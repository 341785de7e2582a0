"""`socnav db upgrade|check` and `socnav admin create-user`."""

import json

from typer.testing import CliRunner

from server.cli import app


def test_db_upgrade_check_and_create_user(tmp_path):
    url = f"sqlite:///{tmp_path / 'cli.db'}"
    run = CliRunner().invoke
    r = run(app, ["db", "upgrade", "--database-url", url])
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["revision"] is not None
    r = run(app, ["db", "check", "--database-url", url])
    assert r.exit_code == 0 and json.loads(r.stdout)["ok"] is True
    r = run(
        app,
        [
            "admin",
            "create-user",
            "-u",
            "ana",
            "--password",
            "long-enough-pw",
            "--database-url",
            url,
        ],
    )
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout) == {"created": "ana"}
    r = run(
        app,
        [
            "admin",
            "create-user",
            "-u",
            "ana",
            "--password",
            "long-enough-pw",
            "--database-url",
            url,
        ],
    )
    assert r.exit_code == 1
    r = run(
        app, ["admin", "create-user", "-u", "bob", "--password", "short", "--database-url", url]
    )
    assert r.exit_code != 0 and "password" in r.output

    from server.auth import verify_password
    from server.db.engine import make_engine, make_sessionmaker
    from server.db.models import ExperimenterUser

    eng = make_engine(url)
    with make_sessionmaker(eng)() as db:
        (user,) = db.query(ExperimenterUser).all()
        assert user.username == "ana" and user.password_hash.startswith("$argon2")
        assert verify_password(user.password_hash, "long-enough-pw")
    eng.dispose()


def test_db_check_fails_on_unmigrated_database(tmp_path):
    url = f"sqlite:///{tmp_path / 'none.db'}"
    r = CliRunner().invoke(app, ["db", "check", "--database-url", url])
    assert r.exit_code == 1 and json.loads(r.stdout)["ok"] is False


def test_bench_db_writes_every_tick_once():
    r = CliRunner().invoke(app, ["bench", "db", "--batches", "6", "--batch-ticks", "20"])
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert out["rows"] == out["rows_expected"] == 120
    assert out["batch_ms_median"] > 0


def test_study_validate_and_demo_config(tmp_path):
    run = CliRunner().invoke
    r = run(app, ["study", "demo-config"])
    assert r.exit_code == 0
    cfg = json.loads(r.stdout)
    good = tmp_path / "good.json"
    good.write_text(json.dumps(cfg))
    r = run(app, ["study", "validate", str(good)])
    assert r.exit_code == 0 and json.loads(r.stdout)["trials"] == 31
    cfg["haptic_gain_kp_n"] = 0
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(cfg))
    r = run(app, ["study", "validate", str(bad)])
    assert r.exit_code == 1
    assert json.loads(r.stdout)["errors"][0]["loc"] == ["haptic_gain_kp_n"]
    r = run(app, ["study", "validate", str(tmp_path / "missing.json")])
    assert r.exit_code == 1
