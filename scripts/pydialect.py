"""The mavarm MAVLink dialect for pymavlink, built and imported one way for every script.

    import pydialect                        # scripts/ on sys.path (a script in scripts/ has it)
    mavarm = pydialect.load(DIALECT_DIR)    # DIALECT_DIR/mavarm.py, built there if it is missing
    mavarm = pydialect.load()               # built once into build/py of the checkout

`build(out_dir)` runs mavgen on dialects/mavarm.xml (which includes common.xml) and writes
out_dir/mavarm.py; `load` imports that file as the module `mavarm` without touching sys.path.
From the shell: `python3 scripts/pydialect.py [OUT_DIR]` (what scripts/pymavlink-dialect runs)
prints the path of mavarm.py.
"""
import contextlib
import importlib.util
import os
import sys

os.environ.setdefault("MAVLINK20", "1")

ROOT = os.path.abspath(os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
XML = os.path.join(ROOT, "dialects", "mavarm.xml")
DEFAULT_DIR = os.path.join(ROOT, "build", "py")


def build(out_dir=DEFAULT_DIR, xml=XML):
    """Generate out_dir/mavarm.py from `xml` with mavgen; returns its path."""
    # mavgen's command-line entry moves between pymavlink releases: call its function.
    from pymavlink.generator import mavgen
    os.makedirs(out_dir, exist_ok=True)
    out = os.path.join(out_dir, "mavarm.py")
    # validate=False: the vendored common.xml is newer than the schema shipped with pymavlink.
    opts = mavgen.Opts(out, wire_protocol="2.0", language="Python3", validate=False)
    # mavgen reports its progress on stdout: to stderr, so that a script's stdout stays its own
    with contextlib.redirect_stdout(sys.stderr):
        ok = mavgen.mavgen(opts, [xml])
    if not ok:
        raise RuntimeError("mavgen failed on " + xml)
    return out


def load(dialect_dir=None):
    """The dialect module from dialect_dir/mavarm.py (default build/py), built when missing."""
    path = os.path.join(dialect_dir or DEFAULT_DIR, "mavarm.py")
    if not os.path.exists(path):
        build(os.path.dirname(path))
    if "mavarm" in sys.modules and getattr(sys.modules["mavarm"], "__file__", None) == path:
        return sys.modules["mavarm"]
    spec = importlib.util.spec_from_file_location("mavarm", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules["mavarm"] = module
    spec.loader.exec_module(module)
    return module


if __name__ == "__main__":
    print(build(sys.argv[1] if len(sys.argv) > 1 else DEFAULT_DIR))
