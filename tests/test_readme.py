"""The README stays a guide: short enough to read, every flag that its commands and the two guides'
commands use exists, no path outside the repository. Each check is a small function on text, tested on the real files and on a
hand-made bad case, so that it can fail."""
import contextlib
import functools
import io
import os
import re
import runpy
import subprocess
import sys
from pathlib import Path
from unittest import mock

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
GUIDES = (ROOT / "docs" / "awml.md", ROOT / "docs" / "rwm.md")
MAX_BYTES = 21_000
OUTSIDE = ".." + "/shared"  # written in two pieces so that this file does not contain it
BINARY_SUFFIXES = {".png", ".gif", ".jpg", ".jpeg", ".pt", ".npy", ".npz", ".pdf"}


def readme_text():
    return README.read_text(encoding="utf-8")


# -- (a) size --------------------------------------------------------------------------------------


def within_limit(text, limit=MAX_BYTES):
    """Counted in UTF-8 bytes, the stricter count (Greek letters and arrows take two or three)."""
    return len(text.encode("utf-8")) <= limit


def test_readme_is_at_most_21000_bytes():
    text = readme_text()
    assert within_limit(text), f"README.md has {len(text.encode()):,} bytes, more than {MAX_BYTES:,}"
    assert within_limit("x" * MAX_BYTES)
    assert not within_limit("x" * (MAX_BYTES + 1))
    assert not within_limit("γ" * (MAX_BYTES // 2 + 1))  # fewer characters than the limit, more bytes


# -- (b) every flag of a README or guide command exists ---------------------------------------------


def command_snippets(text):
    """Command text from a markdown document: each line of a fenced block (continuation lines
    joined, `# comments` dropped) and each inline code span outside the fences."""
    snippets, prose, in_fence = [], [], False
    for line in text.splitlines():
        if line.lstrip().startswith("```"):
            in_fence = not in_fence
        elif in_fence:
            snippets.append(re.split(r"(?:^|\s)#", line, maxsplit=1)[0])
        else:
            prose.append(line)
    joined = []
    for s in snippets:  # bash line continuations
        if joined and joined[-1].rstrip().endswith("\\"):
            joined[-1] = joined[-1].rstrip()[:-1] + " " + s
        else:
            joined.append(s)
    inline = [" ".join(m.split()) for m in re.findall(r"`([^`]+)`", "\n".join(prose))]
    return joined + inline


def script_calls(snippet, root=ROOT):
    """(script, subcommand or None, flags) for every `python <script>.py ...` of a repo script in
    one snippet; a command ends at &&, ||, ; or a pipe."""
    calls = []
    for part in re.split(r"&&|\|\||;|\s\|\s", snippet):
        m = re.search(r"(?:^|\s)python3?\s+([\w-]+\.py)\b(.*)", part)
        if not m or not (root / m.group(1)).is_file():
            continue
        tokens = m.group(2).split()
        sub = tokens[0] if tokens and re.fullmatch(r"[a-z][a-z_0-9]*", tokens[0]) else None
        flags = sorted({t.split("=", 1)[0] for t in tokens if re.match(r"--[A-Za-z0-9]", t)})
        calls.append((m.group(1), sub, flags))
    return calls


@functools.lru_cache(maxsize=None)
def help_text(script, sub=None):
    """`python <script> [sub] --help`'s output, run once per (script, sub) in this process (its imports
    are loaded already, so this costs no torch start-up per script)."""
    argv, out = sys.argv, io.StringIO()
    sys.argv = [script] + ([sub] if sub else []) + ["--help"]
    try:
        with mock.patch.dict(os.environ, COLUMNS="200"), contextlib.redirect_stdout(out):
            with pytest.raises(SystemExit) as e:
                runpy.run_path(str(ROOT / script), run_name="__main__")
    finally:
        sys.argv = argv
    assert e.value.code in (0, None), f"{script} {sub or ''} --help exited with {e.value.code}"
    return out.getvalue()


def unknown_flags(text, helper=help_text):
    """'script [sub] --flag' for every flag of a command in the markdown text that the script's help lacks."""
    calls = [c for s in command_snippets(text) for c in script_calls(s)]
    missing = []
    for script, sub, flags in calls:
        h = helper(script, sub)
        missing += [f"{script}{' ' + sub if sub else ''} {f}" for f in flags
                    if not re.search(r"(?<![\w-])" + re.escape(f) + r"(?![\w-])", h)]
    return sorted(set(missing))


# the scripts and subcommands each document must quote (so that the check runs over real commands)
EXPECTED_CALLS = {
    README: {("gamma_progress.py", None), ("baselines.py", "compare"), ("rwm.py", "table")},
    GUIDES[0]: {("envs.py", "playroom"), ("gamma_progress.py", None), ("baselines.py", None),
                ("baselines.py", "compare"), ("baselines.py", "ladder")},
    GUIDES[1]: {("envs.py", "voxelmine"), ("dreamer_lite.py", None), ("rwm.py", None), ("rwm.py", "table"),
                ("rwm.py", "figure4")},
}


@pytest.mark.parametrize("doc", [README, *GUIDES], ids=lambda p: str(p.relative_to(ROOT)))
def test_command_flags_exist(doc):
    text = doc.read_text(encoding="utf-8")
    calls = [c for s in command_snippets(text) for c in script_calls(s)]
    assert EXPECTED_CALLS[doc] <= {c[:2] for c in calls}, {c[:2] for c in calls}
    assert unknown_flags(text) == []


def test_unknown_flags_are_found():
    bad = ("```bash\npython rwm.py --chooser greedy --no-such-flag  # --not-this-one: a comment\n```\n"
           "and inline `python baselines.py compare --quick --made-up=3`, `python envs.py voxelmine --bench`\n")
    assert unknown_flags(bad) == ["baselines.py compare --made-up", "rwm.py --no-such-flag"]


# -- (c) no path outside the repository ------------------------------------------------------------


def tracked_files(root=ROOT):
    try:
        out = subprocess.run(["git", "ls-files", "-z"], cwd=root, capture_output=True, check=True).stdout
        return [root / p for p in out.decode().split("\0") if p]
    except (OSError, subprocess.CalledProcessError):  # no git: every file but hidden folders and runs/
        paths = []
        for d, dirs, files in os.walk(root):
            dirs[:] = [x for x in dirs if not x.startswith(".") and x not in ("runs", "__pycache__")]
            paths += [Path(d) / f for f in files]
        return paths


def files_containing(needle, paths):
    hits = []
    for p in paths:
        if p.suffix.lower() in BINARY_SUFFIXES or not p.is_file():
            continue
        data = p.read_bytes()
        if b"\0" not in data[:8192] and needle.encode() in data:
            hits.append(p)
    return hits


def test_no_tracked_file_names_a_path_outside_the_repo(tmp_path):
    hits = files_containing(OUTSIDE, tracked_files())
    assert hits == [], f"{OUTSIDE} in: {', '.join(str(p.relative_to(ROOT)) for p in hits)}"
    (tmp_path / "bad.md").write_text(f"see {OUTSIDE}/papers", encoding="utf-8")
    (tmp_path / "fig.png").write_bytes(OUTSIDE.encode())
    assert files_containing(OUTSIDE, sorted(tmp_path.iterdir())) == [tmp_path / "bad.md"]


# -- RWM Table 1 as published: the table command's rows, pasted ------------------------------------------
TABLE1_HEADER = "| agent | training steps | env steps trained | seeds | stone | iron | gold | diamond | SVR |"


def published_table1(text):
    """The data rows of the one RWM Table 1 in text (its header is TABLE1_HEADER), without the paper's
    bracketed rows."""
    lines = text.splitlines()
    assert lines.count(TABLE1_HEADER) == 1, "one RWM Table 1 per file"
    rows = []
    for line in lines[lines.index(TABLE1_HEADER) + 2:]:
        if not line.startswith("|"):
            break
        if not line.startswith("| ["):
            rows.append(line)
    return rows


@pytest.mark.parametrize("doc", ["README.md", "docs/rwm.md"])
def test_published_rwm_table1_is_the_table_command_over_results(doc):
    """`python rwm.py table --runs results --episodes 200` prints every published row, in its order and labels."""
    import envs
    import rwm
    evals, _ = rwm.load_evals(str(ROOT / "results"), envs.EVAL_WORLDS_START, 200)
    expected = rwm.table_markdown(rwm.table_rows(evals)).splitlines()
    assert expected[0] == TABLE1_HEADER
    assert published_table1((ROOT / doc).read_text()) == expected[2:]


def test_published_table1_reader_skips_the_paper_rows_and_stops_at_the_table_end():
    text = "\n".join(["x", TABLE1_HEADER, "|---|", "| RWM a | 1 |", "| [paper: RWM] | [5M] |", "| RWM b | 2 |", "",
                      "| RWM c | 3 |"])
    assert published_table1(text) == ["| RWM a | 1 |", "| RWM b | 2 |"]
    with pytest.raises(AssertionError):
        published_table1(text + "\n" + TABLE1_HEADER)


# -- (e) the published AWML table is the compare command named above it -----------------------------------


def published_awml_table(text, header):
    """The arguments of the compare command above the table (the last `python baselines.py compare ... --no-run`
    line before it) and the table's lines, from its header to its last row."""
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if line == header)
    command = [c for c in command_snippets("\n".join(lines[:start]))
               if c.strip().startswith("python baselines.py compare") and "--no-run" in c][-1]
    end = start
    while end < len(lines) and lines[end].startswith("|"):
        end += 1
    return command.split()[3:], lines[start:end]


@functools.cache
def compare_headline(argv):
    """headline_markdown's lines over the runs of a compare command line (a tuple of its arguments), and
    whether every run it names has finished; loaded once for both documents."""
    import baselines
    parser = baselines.compare_parser()
    with contextlib.chdir(ROOT):
        _, configs = baselines.compare_configs(parser, parser.parse_args(list(argv)))
        results = baselines.load_results(configs)
    return baselines.headline_markdown(results).splitlines(), len(results) == len(configs)


@pytest.mark.parametrize("doc", ["README.md", "docs/awml.md"])
def test_published_awml_table_is_the_compare_command_over_results(doc):
    """Tables 1-2 and the animate share, as published, are headline_markdown over the runs that the command
    above the table aggregates, so no cell is typed by hand."""
    import baselines
    argv, published = published_awml_table((ROOT / doc).read_text(encoding="utf-8"), baselines.HEADLINE_HEADER)
    table, complete = compare_headline(tuple(argv))
    assert complete, "the command's sweep folder misses runs"
    assert published == table


def test_published_awml_table_reader_finds_the_command_and_the_rows():
    text = "\n".join(["```bash", "python baselines.py compare --quick --out x --no-run  # note", "```", "",
                      "| method | T |", "|---|", "| gamma | 1 |", "", "| not | this |"])
    assert published_awml_table(text, "| method | T |") == (["--quick", "--out", "x", "--no-run"],
                                                             ["| method | T |", "|---|", "| gamma | 1 |"])
    with pytest.raises(StopIteration):
        published_awml_table(text, "| no | such header |")
