"""docs/plugins.md's tutorial, followed literally in a fresh folder, gives a plugin topto lists.

The tutorial's files and shell blocks are taken from the guide itself (marked with
``<!-- tutorial-file: PATH -->`` and ``<!-- tutorial-shell -->``), in order, and run in a
new virtual environment that sees this machine's packages (topto included) but
installs the plugin into itself only.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import textwrap

import pytest

GUIDE = os.path.join(os.path.dirname(__file__), os.pardir, "docs", "plugins.md")
STEP = re.compile(r"<!-- tutorial-(file: (?P<file>\S+)|shell) -->\n```[a-z]*\n(?P<body>.*?)```", re.S)


def tutorial_steps(text: str) -> list[tuple[str | None, str]]:
    """``(file or None for a shell block, content)`` of each marked block, in order."""
    return [(m.group("file"), m.group("body")) for m in STEP.finditer(text)]


def test_guide_has_the_tutorial_steps():
    steps = tutorial_steps(open(GUIDE, encoding="utf-8").read())
    files = [f for f, _ in steps if f]
    assert "topto-hello/pyproject.toml" in files and "topto-hello/topto_hello/plugin.py" in files
    assert sum(f is None for f, _ in steps) == 2


@pytest.fixture(scope="module")
def venv(tmp_path_factory):
    """A virtual environment over this interpreter's packages, with a ``topto`` command of its own."""
    root = tmp_path_factory.mktemp("guide") / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", str(root)], check=True)
    if sys.prefix != sys.base_prefix:
        # This interpreter is itself a venv: --system-site-packages gives the base
        # interpreter's packages, not ours (topto among them). Add ours, .pth files included.
        import sysconfig

        ours = sysconfig.get_paths()["purelib"]
        theirs = subprocess.run([str(root / "bin" / "python"), "-c",
                                 "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                                check=True, capture_output=True, text=True).stdout.strip()
        with open(os.path.join(theirs, "_outer_venv.pth"), "w") as f:
            f.write(f"import site; site.addsitedir({ours!r})\n")
    bin_dir = root / "bin"
    # What installing topto gives: its console script, here running the venv's interpreter.
    (bin_dir / "topto").write_text(f"#!{bin_dir / 'python'}\nfrom topto.app.cli import main\nmain()\n")
    (bin_dir / "topto").chmod(0o755)
    return root


def test_tutorial_followed_literally_yields_a_listed_plugin(venv, tmp_path):
    env = {**os.environ, "PATH": f"{venv / 'bin'}{os.pathsep}{os.environ['PATH']}", "VIRTUAL_ENV": str(venv)}
    env.pop("TOPTO_DISABLE_PLUGIN_AUTOLOAD", None)
    env.pop("PYTHONPATH", None)
    start = tmp_path / "empty"
    start.mkdir()
    cwd, outputs = start, []
    for file, body in tutorial_steps(open(GUIDE, encoding="utf-8").read()):
        if file is not None:            # files are named from the folder the tutorial starts in
            target = start / file
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_text(body)
            continue
        # Each shell block runs as written; its final directory carries over to the next.
        script = textwrap.dedent(f"""\
            set -e
            cd {cwd}
            {body}
            pwd > {tmp_path / 'cwd'}
            """)
        proc = subprocess.run(["bash", "-c", script], env=env, capture_output=True, text=True)
        assert proc.returncode == 0, f"tutorial block failed:\n{body}\n{proc.stdout}\n{proc.stderr}"
        outputs.append(proc.stdout)
        cwd = (tmp_path / "cwd").read_text().strip()
    listing = outputs[-1]
    assert re.search(r"hello\s*│\s*0\.1\.0\s*│\s*path: wave\s*│\s*ok", listing), listing
    assert "final: status" in listing and "1 passed" in listing
