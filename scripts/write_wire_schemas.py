"""Write vdamp_dash/schemas/*.json from the wire's definitions (their bounds: the Structs' and the
bounds tables'); ``tests/test_wire_golden.py`` fails when the shipped files differ."""

from vdamp_dash.wire.schemas import main

if __name__ == "__main__":
    main()
