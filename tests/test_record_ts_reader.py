"""vdamp's MCAP recordings read by another implementation: the TypeScript MCAP libraries
(``@mcap/core``, ``@mcap/support``, ``@mcap/nodejs``) that Foxglove opens files with.

``tests/js/read_mcap.mjs`` reads a file with them and prints what it found as JSON; these tests
check it against what vdamp wrote. ``scripts/test.sh`` installs the packages
(``npm install --prefix tests/js``); the fixture installs them if they are missing.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest

from tests.test_record_fixtures import session_messages, write_session
from vdamp_dash import wire

JS = Path(__file__).parent / "js"


@pytest.fixture(scope="module")
def read_ts():
    node, npm = shutil.which("node"), shutil.which("npm")
    assert node and npm, "Node.js and npm are needed (scripts/test.sh installs them)"
    if not (JS / "node_modules" / "@mcap" / "core").is_dir():
        subprocess.run([npm, "install", "--no-audit", "--no-fund", "--silent"], cwd=JS, check=True)

    def read(path) -> dict:
        out = subprocess.run(
            [node, str(JS / "read_mcap.mjs"), str(path)],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert out.returncode == 0, out.stderr
        return json.loads(out.stdout)

    return read


def test_a_recording_reads_the_same_with_the_typescript_libraries(read_ts, tmp_path):
    path = tmp_path / "session.mcap"
    s = session_messages(duration=2.0, joints=2, record_from=0.5)
    write_session(path, s)
    got = read_ts(path)
    assert got["messageCount"] == len(s.messages)
    assert got["chunkCompression"] == ["zstd"]
    expected: dict[str, list[bytes]] = {}
    for topic, data, _ in s.messages:
        expected.setdefault(topic, []).append(data)
    assert {t: v["count"] for t, v in got["topics"].items()} == {
        t: len(v) for t, v in expected.items()
    }
    for topic, info in got["topics"].items():
        assert info["ordered"]  # log times never go back
        assert info["first"].encode() == expected[topic][0]  # the recorded bytes
    kinds = {c["topic"]: c for c in got["channels"].values()}
    for topic, channel in kinds.items():
        kind = wire.kind_of(topic)
        assert channel["messageEncoding"] == "json"
        schema = got["schemas"][str(channel["schemaId"])]
        assert schema["encoding"] == "jsonschema"
        assert schema["text"].encode() == wire.schema_bytes(kind)  # the shipped schema
    # samples and estimates carry their stamp as publish_time (what Foxglove can plot against)
    assert got["topics"]["vdamp/rig1/sample"]["publishTimes"] == len(expected["vdamp/rig1/sample"])
    assert [m["name"] for m in got["metadata"]] == ["vdamp.session", "vdamp.session.end"]
