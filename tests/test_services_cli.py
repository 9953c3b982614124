"""The flags of ``vdamp sim`` and ``vdamp estimator``: profiles and excitations from flags, and
errors that name the flag (exit 2, before any network is touched)."""

from __future__ import annotations

import argparse

import pytest

import sim
from vdamp_dash.cli import main
from vdamp_dash.sim_service import add_arguments, excitation_from_args, reference_from_args


def _args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    return parser.parse_args(list(argv))


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        ((), {"profile": "constant", "value": 3.0}),
        (("--value", "4.5"), {"profile": "constant", "value": 4.5}),
        (("--profile", "eq31"), {"profile": "eq31"}),
        (("--profile", "eq31", "--a1", "2"), {"profile": "eq31", "a1": 2.0}),
        (
            ("--profile", "steps", "--values", "2,4,3", "--period", "5"),
            {"profile": "steps", "values": [2.0, 4.0, 3.0], "period": 5.0},
        ),
        (
            (
                "--profile",
                "sine",
                "--mean",
                "3",
                "--sine-amplitude",
                "1",
                "--sine-frequency",
                "0.1",
            ),
            {"profile": "sine", "mean": 3.0, "amplitude": 1.0, "frequency": 0.1},
        ),
        (
            ("--profile", "ramp", "--start", "1", "--end", "5", "--ramp-duration", "30"),
            {"profile": "ramp", "start": 1.0, "end": 5.0, "duration": 30.0},
        ),
        (("--joints", "3", "--joint", "2"), {"profile": "constant", "value": 3.0, "joint": 2}),
    ],
)
def test_reference_flags(argv, expected):
    d = reference_from_args(_args(*argv))
    assert d == expected
    sim.profile_from_dict(d)


def test_excitation_flags():
    exc = excitation_from_args(
        _args("--excitation", "sine", "--amplitude", "0.4", "--frequency", "1.5", "--hold", "1")
    )
    assert exc == sim.Excitation(kind="sine", amplitude=0.4, frequency=1.5, hold_duration=1.0)
    assert excitation_from_args(_args()) == sim.Excitation()


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (
            ["sim", "--profile", "steps", "--value", "3"],
            "--value: not a parameter of --profile steps",
        ),
        (["sim", "--profile", "steps", "--period", "5"], "--values: missing"),
        (["sim", "--profile", "steps", "--values", "2,x", "--period", "1"], "--values '2,x'"),
        (["sim", "--value", "500"], "--value: the damping reaches 500"),
        (
            [
                "sim",
                "--profile",
                "sine",
                "--mean",
                "1",
                "--sine-amplitude",
                "3",
                "--sine-frequency",
                "1",
            ],
            "--sine-amplitude: the damping reaches -2",
        ),  # fmt: skip
        # within the wire's bounds too: the status shows it, and no receiver would refuse it
        (
            [
                "sim",
                "--profile",
                "sine",
                "--mean",
                "3",
                "--sine-amplitude",
                "1",
                "--sine-frequency",
                "600",
            ],
            "--sine-frequency: must be in [0, 500], got 600.0",
        ),  # fmt: skip
        (["sim", "--profile", "eq31", "--f1", "1e4"], "--f1: must be in [0, 500], got 10000.0"),
        (
            ["sim", "--profile", "steps", "--values", "2,4", "--period", "2e6"],
            "--period: must be in (0, 1e+06], got 2000000.0",
        ),
        (
            ["sim", "--profile", "ramp", "--start", "1", "--end", "5", "--ramp-duration", "1e9"],
            "--ramp-duration: must be in (0, 1e+06], got 1000000000.0",
        ),
        (["sim", "--amplitude", "-1"], "--amplitude: must be >= 0"),
        (["sim", "--hold", "5", "--hold-every", "4"], "--hold-every: must exceed"),
        (["sim", "--joints", "0"], "--joints 0: must be in [1, 256]"),
        (["sim", "--joint", "2", "--joints", "2"], "--joint 2: must be in [0, 1]"),
        (["sim", "--rate", "0"], "--rate 0.0: must be in (0, 100000] Hz"),
        (["sim", "--device", "a/b"], "--device 'a/b': must be 1 to 64 characters"),
        (["sim", "--connect", "nonsense"], "--connect 'nonsense': not a zenoh endpoint"),
        (["estimator", "--lambda-min", "2"], "--lambda-min: must be in (0.0, 1.0]"),
        (["estimator", "--device", "a b"], "--device 'a b'"),
    ],
)
def test_bad_flags_exit_2_naming_the_flag(argv, message, capsys):
    assert main([*argv, "--no-multicast"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("vdamp: error: ") and message in err, err
