"""`vdamp bench pipeline` runs its processes with the config it is given (a short real run)."""

from __future__ import annotations

import json

from vdamp_dash.cli import main


def test_a_missing_zenoh_config_is_named(tmp_path, capsys):
    missing = tmp_path / "nope.json5"
    assert main(["bench", "pipeline", "--zenoh-config", str(missing), "--duration", "1"]) == 2
    assert f"--zenoh-config {missing}: no such file" in capsys.readouterr().err


def test_the_config_reaches_every_process_of_the_bench(tmp_path):
    # a namespace: had the config reached the services but not the bench's watcher (or the
    # other way round), their keys would differ and no sample or estimate arrive. (Not the
    # low-latency transport of the README's figures: in one full run its estimator received
    # no sample at all.)
    conf = tmp_path / "namespace.json5"
    conf.write_text('{namespace: "bench-ns"}')
    out = tmp_path / "r.json"
    # (a long warm-up: on a loaded machine the sim takes seconds to start publishing)
    argv = ["bench", "pipeline", "--joints", "1", "--duration", "2", "--warmup", "8"]
    main([*argv, "--baseline", "0", "--zenoh-config", str(conf), "--json", str(out)])
    (case,) = json.loads(out.read_text())["cases"]
    assert case["case"] == "estimator" and case["joints"] == 1
    assert case["samples"] > 0 and case["estimates"] > 0, case
