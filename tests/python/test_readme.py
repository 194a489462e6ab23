"""Every shell block of the README and of the pages in docs/ runs as written, from the
repository's root, on the shipped data (`taskseq` is the release binary the suite built, first
on PATH), in the order of the files (docs/tutorial.md's steps build on each other). A block the
suite cannot run here says why in an HTML comment on the line before it
(`<!-- not run by the suite: ... -->`)."""

import os
import re
import shutil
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
PAGES = [ROOT / "README.md"] + sorted((ROOT / "docs").glob("*.md"))
ALL = [(p.relative_to(ROOT).as_posix(), *b) for p in PAGES for b in blocks(p)]


def test_the_readme_and_the_docs_have_shell_blocks_and_say_why_they_skip_any():
    assert len(README) >= 4 and len(ALL) >= 15
    skipped = [(f, line, why) for f, line, _, why in ALL if why]
    print(f"\n{len(ALL)} blocks, {len(skipped)} not run: {skipped}")
    assert all(why for *_, why in skipped)
    assert {"README.md", "docs/tutorial.md"} <= {f for f, *_ in ALL}


#: What the blocks write under taskseq-out/ (gitignored), cleared first so that a second run of
#: the suite starts as a reader's first does.
OUTPUTS = ["bags", "execute_sim_panda", "imported", "sequence", "sweep", "tutorial"]


@pytest.fixture(scope="module", autouse=True)
def fresh_outputs():
    for name in OUTPUTS:
        shutil.rmtree(ROOT / "taskseq-out" / name, ignore_errors=True)


@pytest.mark.parametrize("page,line,body,skip", ALL, ids=[f"{b[0]}:{b[1]}" for b in ALL])
def test_a_shell_block_runs(page, line, body, skip):
    if skip:
        pytest.skip(skip)
    env = {**os.environ, "PATH": f"{taskseq_bin().parent}{os.pathsep}{os.environ['PATH']}"}
    start = time.perf_counter()
    run = subprocess.run(["bash", "-euo", "pipefail", "-c", body], cwd=ROOT, env=env, capture_output=True,
                         text=True, timeout=900)
    print(f"\n{page}:{line}: {time.perf_counter() - start:.1f} s")
    assert run.returncode == 0, f"{page}:{line}\n{body}\n{run.stderr[-3000:]}"
