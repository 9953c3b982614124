"""What a walk through the user documentation found: the claims corrected in docs/recording.md
and docs/dashboard.md are what the code and the libraries do."""

from __future__ import annotations

import inspect
import json
import re
import time
from pathlib import Path

import pytest
import zenoh
from mcap.exceptions import EndOfFile
from mcap.reader import NonSeekingReader

from tests.conftest import wait_until
from tests.test_record_fixtures import session_messages, write_session
from vdamp_dash import cli, mcap_io, wire
from vdamp_dash.estimator_service import EstimatorService
from vdamp_dash.recorder import Recorder
from vdamp_dash.replay import ReplayController
from vdamp_dash.zenoh_conf import free_tcp_endpoint, test_config

DOCS = Path(__file__).parents[1] / "docs"
RECORDING = (DOCS / "recording.md").read_text()
FLAT = " ".join(RECORDING.split())


@pytest.fixture(scope="module")
def killed(tmp_path_factory):
    """A file whose recorder was killed: chunks on disk, no summary."""
    path = tmp_path_factory.mktemp("walk") / "killed.mcap"
    write_session(path, session_messages(duration=2.0, record_from=0.5), finish=False)
    with mcap_io.open_recording(path) as r:
        assert r.problem and r.problem.startswith("file was not closed properly")
    return path


def _read(path, **kw) -> tuple[int, str | None]:
    n, ended = 0, None
    with open(path, "rb") as fh:
        try:
            for _ in NonSeekingReader(fh).iter_messages(**kw):
                n += 1
        except EndOfFile:
            ended = "EndOfFile"
    return n, ended


def test_what_mcaps_sequential_reader_gives_of_a_killed_recorders_file(killed):
    with mcap_io.open_recording(killed) as r:
        on_disk = r.message_count
    assert on_disk > 0
    assert _read(killed, log_time_order=False) == (on_disk, "EndOfFile")
    assert _read(killed) == (0, "EndOfFile")  # the default log_time_order=True
    assert "`NonSeekingReader` with `iter_messages(log_time_order=False)`" in FLAT
    assert "raises `mcap.exceptions.EndOfFile` where the file ends" in FLAT
    assert "it raises `EndOfFile` having yielded nothing" in FLAT


def test_the_killed_recorder_message_names_the_file_to_repair(killed, tmp_path, capsys):
    assert cli.main(["estimate", str(killed), "-o", str(tmp_path / "e.csv"), "--no-progress"]) == 0
    err = capsys.readouterr().err
    assert f"(vdamp record --repair {killed} writes a fixed copy)" in err, err
    assert "(vdamp record --repair 20261214T031500Z_rig1.mcap writes a fixed copy)" in FLAT


def test_the_replay_controllers_signature_is_the_one_documented():
    m = re.search(r"`ReplayController\((session, \*, [^`]*)\)`", FLAT)
    assert m, "no ReplayController(...) signature in docs/recording.md"
    documented = [p.strip() for p in m.group(1).split(",")]
    actual = [
        p.name if p.default is inspect.Parameter.empty else f"{p.name}={p.default!r}"
        for p in inspect.signature(ReplayController).parameters.values()
    ]
    actual.insert(1, "*")
    assert documented == actual


def test_the_session_metadata_documented_is_what_the_recorder_writes(tmp_path):
    part = FLAT.split("**Metadata** `vdamp.session`, written at the start:", 1)[1]
    part = part.split("and per device that answered", 1)[0]
    documented = set(re.findall(r"`([a-z_]+)`", part))
    with zenoh.open(test_config(listen=free_tcp_endpoint())) as session:
        rec = Recorder(session, tmp_path, state_timeout_s=0.05)
        path = rec.start()
        rec.stop()
    with mcap_io.open_recording(path) as r:
        written = dict(r.metadata)[mcap_io.SESSION_METADATA]
    assert documented - {"false"} == set(written)
    assert written["estimator_state_asked"] == "true"


def test_a_live_estimator_also_estimates_replayed_samples(tmp_path):
    """What the doc warns of: with a ``vdamp estimator`` on the network, a replay's samples get a
    second estimate on the same key, even with ``--kind sample --kind estimate``."""
    assert "two estimates per sample, whatever `--kind` says" in FLAT
    path = tmp_path / "s.mcap"
    write_session(path, session_messages(duration=1.5, record_from=0.2))
    with mcap_io.open_recording(path) as r:
        samples = r.counts[wire.sample_key("rig1")]
        recorded = r.counts[wire.estimate_key("rig1")]
    assert samples > 0 and recorded > 0
    ep = free_tcp_endpoint()
    got: list[bytes] = []
    with (
        zenoh.open(test_config(listen=ep)) as live,
        zenoh.open(test_config(connect=ep)) as player,
        EstimatorService(live),
    ):
        sub = live.declare_subscriber(
            wire.estimate_key("rig1"), lambda s: got.append(s.payload.to_bytes())
        )
        time.sleep(0.5)
        with ReplayController(player, kinds=["sample", "estimate"]) as ctl:
            ctl.load(path)
            ctl.speed = 0
            ctl.play()
            assert ctl.wait(30) and ctl.error is None
        assert wait_until(lambda: len(got) >= recorded + samples - 5, timeout=20)
        sub.undeclare()
    seqs = [json.loads(p)["seq"] for p in got]
    twice = sum(1 for s in set(seqs) if seqs.count(s) == 2)
    assert twice >= min(samples, recorded) - 5, (len(got), samples, recorded)


def test_the_dashboard_connects_to_a_router_as_a_client_like_every_other_process():
    for doc in ("dashboard.md", "services.md", "wire.md"):
        for line in (DOCS / doc).read_text().splitlines():
            if re.match(r"\s*vdamp \w+ .*--connect tcp/192\.168\.1\.10:7447", line):
                assert "--mode client" in line, f"{doc}: {line}"


def test_the_readme_gives_the_dashboards_decimation_default():
    from vdamp_dash.dashboard import app

    readme = " ".join((DOCS.parent / "README.md").read_text().split())
    m = re.search(r"min/max decimation to at most ([\d,]+) points per series by default", readme)
    assert m, "README: no decimation figure"
    assert int(m.group(1).replace(",", "")) == app.MAX_POINTS
    assert "(Debian chromium, Node.js and the TypeScript MCAP libraries, test extras)" in readme
    script = (DOCS.parent / "scripts" / "test.sh").read_text()
    assert "apt-get install -y -qq chromium" in script and "nodejs npm" in script
    assert "cd tests/js && npm install" in script and '".[test]"' in script


def test_every_flag_of_the_commands_is_in_the_docs():
    """Each flag of a command is named in README.md or docs/ (the estimator's parameter flags
    as the fields they set, with ``-`` for ``_``)."""
    import argparse
    import importlib

    from estimator import FIELD_NAMES
    from vdamp_dash.cli import COMMANDS

    text = "\n".join(p.read_text() for p in [DOCS.parent / "README.md", *DOCS.glob("*.md")])
    params = {"--" + f.replace("_", "-") for f in FIELD_NAMES}
    assert "Every `EstimatorParams` field is a flag, with `-` for `_`" in text
    for field in FIELD_NAMES:
        assert f"`{field}`" in (DOCS / "wire.md").read_text(), field
    for name, module in COMMANDS.items():
        if name == "bench":
            continue
        parser = argparse.ArgumentParser()
        importlib.import_module(module).add_arguments(parser)
        flags = {s for a in parser._actions for s in a.option_strings if s.startswith("--")}
        flags -= {"--help", "--output"} | params  # -o is named for --output
        missing = sorted(f for f in flags if not re.search(re.escape(f) + r"(?![a-z-])", text))
        assert missing == [], f"vdamp {name}: {missing}"


def test_what_the_recorder_makes_of_keys_outside_the_wires_kinds(tmp_path):
    """docs/recording.md: sim/excitation gets a json channel with no schema and no metadata, its
    payloads recorded as they came; the wire's kinds their schema; other keys are not recorded
    (issue 19: junk keys must not fill the file's channels)."""
    from mcap.reader import make_reader

    text = " ".join(RECORDING.split())
    assert "with no schema (schema id 0) and no metadata; its payloads are recorded as" in text
    assert "Nothing else is recorded" in text
    ep = free_tcp_endpoint()
    with (
        zenoh.open(test_config(listen=ep)) as a,
        zenoh.open(test_config(connect=ep)) as b,
        Recorder(b, tmp_path, state_timeout_s=0) as rec,
    ):
        time.sleep(0.5)
        a.put("vdamp/rig1/sim/excitation", b"\x00\x01")
        a.put("vdamp/rig1/other", b"\x00\x01")
        a.put("vdamp/rig1/reference", b'{"v":1,"profile":"constant","value":3}')
        assert wait_until(lambda: rec.stats.messages >= 2 and rec.stats.ignored >= 1)
    assert rec.stats.last_ignored == "vdamp/rig1/other: not recorded: not a vdamp key"
    with open(rec.path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        channels = {c.topic: c for c in summary.channels.values()}
        data = {ch.topic: m.data for _, ch, m in reader.iter_messages()}
    assert "vdamp/rig1/other" not in channels
    c = channels["vdamp/rig1/sim/excitation"]
    assert (c.message_encoding, c.schema_id, c.metadata) == ("json", 0, {})
    ref = channels["vdamp/rig1/reference"]
    assert ref.metadata == {"device": "rig1", "kind": "reference"}
    assert summary.schemas[ref.schema_id].name == "vdamp.v1.reference"
    assert summary.schemas[ref.schema_id].data == wire.schema_bytes("reference")
    assert data["vdamp/rig1/sim/excitation"] == b"\x00\x01"


def test_a_device_publishers_status_seq_is_the_next_samples():
    """docs/services.md: a DevicePublisher's status ``seq`` is the one the next sample gets."""
    from vdamp_dash.publisher import DevicePublisher

    services = " ".join((DOCS / "services.md").read_text().split())
    assert "`seq` (the `seq` the next sample will get: 0 before the first)" in services
    got: list[dict] = []
    with zenoh.open(test_config(listen=free_tcp_endpoint())) as session:
        sub = session.declare_subscriber(
            wire.status_key("wd1"), lambda s: got.append(json.loads(s.payload.to_bytes()))
        )
        with DevicePublisher(session, "wd1", 1, status_period=None) as pub:
            pub.publish_status()
            assert [pub.publish(0.0, 1.0, 3.0) for _ in range(3)] == [0, 1, 2]
            assert pub.publish(0.0, float("nan"), 3.0) is None  # rejected: uses up seq 3
            pub.publish_status()
            assert wait_until(lambda: len(got) >= 2)
        sub.undeclare()
    assert [g["seq"] for g in got[:2]] == [0, 4]


def test_the_dashboards_estimator_controls_are_all_in_its_doc():
    """docs/dashboard.md's Estimator control names every parameter the panel has a slider for
    (it missed the dead zone and the band's two terms), and the page's closed-loop switch."""
    from vdamp_dash.dashboard.gui import ESTIMATOR_LOG_SLIDERS, ESTIMATOR_SLIDERS

    doc = " ".join((DOCS / "dashboard.md").read_text().split())
    bullet = doc.split("**Estimator** (`vdamp/D/estimator/config`):", 1)[1].split("- **", 1)[0]
    symbols = {"lambda_min": "λ_min", "lambda_c": "λ_c", "delta": "δ", "rho": "ρ", "p0": "P(0)"}
    for name in [*ESTIMATOR_SLIDERS, *ESTIMATOR_LOG_SLIDERS]:
        assert f"`{name}`" in bullet or symbols.get(name, name) in bullet, name
    assert "**closed loop** switch (`vdamp/D/sim/controller`" in doc
