"""Every shell block of the README runs as written, from the repository's root, on the shipped
data (`taskseq` is the release binary the suite built, first on PATH). A block the suite cannot
run here says why in an HTML comment on the line before it (`<!-- not run by the suite: ... -->`)."""

import os
import re
import subprocess
import time

import pytest

from conftest import ROOT, taskseq_bin

FENCE = re.compile(r"^(?P<indent> *)```sh\n(?P<body>.*?)^(?P=indent)```", re.S | re.M)


def blocks(path):
    """(line, commands, skip reason or None) of each ```sh block of `path`."""
    text = path.read_text()
    out = []
    for m in FENCE.finditer(text):
        line = text[: m.start()].count("\n") + 1
        before = text[: m.start()].rstrip().splitlines()[-1].strip() if m.start() else ""
        skip = re.match(r"<!-- not run by the suite(?: here)?: (.*) -->", before)
        indent = len(m.group("indent"))
        body = "\n".join(l[indent:] for l in m.group("body").splitlines())
        out.append((line, body, skip.group(1) if skip else None))
    return out


README = blocks(ROOT / "README.md")


def test_the_readme_has_shell_blocks_and_says_why_it_skips_any():
    assert len(README) >= 8
    skipped = [(line, why) for line, _, why in README if why]
    print(f"\n{len(README)} blocks, {len(skipped)} not run: {skipped}")
    assert all(why for _, why in skipped)


@pytest.mark.parametrize("line,body,skip", README, ids=[f"README.md:{b[0]}" for b in README])
def test_a_readme_shell_block_runs(line, body, skip):
    if skip:
        pytest.skip(skip)
    env = {**os.environ, "PATH": f"{taskseq_bin().parent}{os.pathsep}{os.environ['PATH']}"}
    start = time.perf_counter()
    run = subprocess.run(["bash", "-euo", "pipefail", "-c", body], cwd=ROOT, env=env, capture_output=True,
                         text=True, timeout=900)
    print(f"\nREADME.md:{line}: {time.perf_counter() - start:.1f} s")
    assert run.returncode == 0, f"README.md:{line}\n{body}\n{run.stderr[-3000:]}"
