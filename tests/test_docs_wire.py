"""docs/wire.md: its examples are valid payloads, and the claims a C implementer relies on hold."""

from __future__ import annotations

import json
import re
from pathlib import Path

import jsonschema
import pytest

from estimator import EstimatorParams
from vdamp_dash import wire

DOC = (Path(__file__).resolve().parents[1] / "docs" / "wire.md").read_text()


def _examples() -> dict[str, list[str]]:
    """kind -> the lines of the ```json blocks in its section (``## sample: ...``)."""
    out: dict[str, list[str]] = {}
    for section in re.split(r"^## ", DOC, flags=re.M):
        kind = section.split(":", 1)[0].strip()
        if kind not in wire.KINDS:
            continue
        for block in re.findall(r"```json\n(.*?)```", section, flags=re.S):
            out.setdefault(kind, []).extend(line for line in block.splitlines() if line.strip())
    return out


EXAMPLES = _examples()


def test_every_kind_has_an_example():
    assert set(EXAMPLES) == set(wire.KINDS)


@pytest.mark.parametrize(
    "kind,line", [(kind, line) for kind, lines in EXAMPLES.items() for line in lines]
)
def test_examples_decode_and_match_the_schema(kind, line):
    wire.decode(kind, line.encode())
    jsonschema.Draft202012Validator(wire.load_schema(kind)).validate(json.loads(line))


def test_example_estimate_answers_the_example_sample():
    # torque signed like the velocity; damping = v'^T w and torque_est = v^T w (eq. 5)
    (s,) = (json.loads(x) for x in EXAMPLES["sample"])
    (e,) = (json.loads(x) for x in EXAMPLES["estimate"])
    assert (s["seq"], s["stamp_ns"]) == (e["seq"], e["stamp_ns"])
    for j, v in enumerate(s["velocity"]):
        assert s["torque"][j] * v > 0
        w = e["weights"][j]
        slope = sum((2 * i + 1) * v ** (2 * i) * wi for i, wi in enumerate(w))
        torque = sum(v ** (2 * i + 1) * wi for i, wi in enumerate(w))
        assert abs(slope - e["damping"][j]) < 0.01
        assert abs(torque - e["torque_est"][j]) < 0.01


def test_config_defaults_column_is_estimator_params():
    section = DOC.split("## config:", 1)[1].split("\n## ", 1)[0]
    rows = re.findall(r"^\| `(\w+)` +\| [^|]+\| [^|]+\| ([^|]+)\|", section, flags=re.M)
    defaults = {name: cell.strip().strip("`").strip('"') for name, cell in rows}
    params = EstimatorParams().to_dict()
    assert set(params) <= set(defaults)
    for name, value in params.items():
        if isinstance(value, str):
            assert defaults[name] == value, name
        else:
            assert float(defaults[name]) == value, name


@pytest.mark.parametrize("x", [1.0, 1e-5, -0.0, 0.1, -123456.789, 2.0 / 3.0, 1e6, 5e-324])
def test_the_c_sketch_format_reads_back_exactly(x):
    # Python's %-formatting is C's printf: "%.17g" and PRIu64 as in the sketch
    boot = "%016x" % 0x5F0C9A41D27E3B86  # noqa: UP031 (printf, as in C)
    fmt = (
        '{"v":1,"seq":%d,"stamp_ns":%d,"position":[%.17g],"velocity":[%.17g],"torque":[%.17g]'
        ',"boot":"%s"}'
    )
    payload = (fmt % (7, 1765000000123456789, x, x, x, boot)).encode()  # noqa: UP031
    for decoded in (wire.decode_sample(payload), wire.read_sample(payload)):
        assert decoded.seq == 7 and decoded.stamp_ns == 1765000000123456789
        assert float(decoded.velocity[0]) == x
    assert wire.read_sample(payload).boot == boot


@pytest.mark.parametrize(
    "payload,reason",
    [
        (
            b'\xef\xbb\xbf{"seq":0,"stamp_ns":0,"position":[0],"velocity":[0],"torque":[0]}',
            "not JSON",
        ),
        (b'{"seq":0,"stamp_ns":0,"position":[0],"velocity":[0],"torque":[0]}\x00', "not JSON"),
        (
            b'{"seq":0,"stamp_ns":0,"position":[0],"velocity":[0],"torque":[0],"normal_force":null}',
            "must not be null",
        ),
        (b'{"seq":1.2e1,"stamp_ns":0,"position":[0],"velocity":[0],"torque":[0]}', "integer"),
    ],
)
def test_what_the_encoding_section_says_is_rejected(payload, reason):
    with pytest.raises(wire.WireError, match=reason):
        wire.read_sample(payload)
    # and what it allows: whitespace around, null in a field outside the tables
    ok = b' {"seq":0,"stamp_ns":0,"position":[0],"velocity":[0],"torque":[0],"x":null}\n'
    assert wire.read_sample(ok).seq == 0


def test_the_estimator_status_example_reports_todays_default_params():
    """The example is what ``vdamp estimator`` reports with its defaults: every field of
    :class:`EstimatorParams`, at its default (it showed ``order`` 2 after the default became 1)."""
    (status,) = (
        json.loads(x) for x in EXAMPLES["status"] if json.loads(x)["service"] == "estimator"
    )
    assert status["params"] == EstimatorParams().to_dict()


def test_every_extension_key_is_in_the_table():
    """The table of vdamp's own keys lists each of ``wire.EXTENSIONS`` (it missed
    ``sim/controller``), and says how many there are."""
    table = DOC.split("vdamp's own processes use", 1)[1].split("\n## ", 1)[0]
    rows = re.findall(r"^\| `vdamp/D/([^`]+)`", table, flags=re.M)
    assert sorted(rows) == sorted(wire.EXTENSIONS.values())
    words = {3: "three", 4: "four", 5: "five", 6: "six"}
    assert table.lstrip().startswith(f"{words[len(rows)]} more keys per device")
