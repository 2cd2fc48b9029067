"""``make docs`` (``python -m toolkit.docs``): the numbers in README.md and docs/*.md that a command
produces, produced by that command.

A page marks such a block with the command that makes it and what to take from its output::

    <!-- make docs
    run: runout validate collapse --quick -o {out}/collapse
    take: {out}/collapse/validation.md § Fits
    -->
    ... what the command gave, written here by make docs ...
    <!-- end make docs: sha256 0123456789abcdef -->

``run:`` lines (one or more, run in order from the repository's root; ``{out}`` is a scratch folder of
this call of make docs, removed after it unless ``--keep DIR`` names it, so a command that several
blocks name runs once) are ``runout ...`` or ``python benchmarks/NAME.py ...``, nothing else.
``take:`` is ``stdout`` (what the last command printed) or a file one of them wrote, whole or one
section of a Markdown file (``§ HEADING``: from that heading to the next of its level or above, the
heading itself left out). ``lines: REGEX`` keeps only the lines it matches; ``fence: text`` puts the
block in a code block; ``tier: long`` marks a study of tens of minutes or more, made only by ``make
docs-long`` (``--long``, which ``--only`` needs too for such a block). The end marker holds a hash of
the body, so a number edited by hand inside a block is caught (``--check``, which tests/test_docs.py
runs) as well as a command the parser no longer takes. What ``--check`` cannot see is a command whose
output changed since make docs last ran: that is what running ``make docs`` after a change is for.

Blocks run one after the other, each command once, with its progress on stderr; a page is rewritten
(to a temporary name, then renamed) only when a block of it changed, and only its blocks' bodies.
"""
from __future__ import annotations

import argparse
import contextlib
import hashlib
import re
import shlex
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BLOCK = re.compile(r"<!-- make docs\n(?P<head>.*?)-->\n(?P<body>.*?)<!-- end make docs: sha256 (?P<sha>[0-9a-f]{16}|-+) -->",
                   re.S)
KEYS = ("run", "take", "lines", "fence", "tier")
TIERS = ("quick", "long")   # long: a study of tens of minutes or more, made only by make docs-long


class DocsError(Exception):
    pass


@dataclass
class Block:
    page: Path
    line: int                 # where its marker starts (1-based), for messages
    runs: list = field(default_factory=list)
    take: str = "stdout"
    lines: str | None = None
    fence: str | None = None
    tier: str = "quick"
    body: str = ""
    sha: str = ""

    @property
    def where(self) -> str:
        return f"{self.page.relative_to(ROOT) if self.page.is_relative_to(ROOT) else self.page}:{self.line}"


def pages(root: Path = ROOT) -> list:
    return [root / "README.md", *sorted((root / "docs").glob("*.md"))]


def digest(body: str) -> str:
    return hashlib.sha256(body.encode()).hexdigest()[:16]


def parse(page: Path, text: str | None = None) -> list:
    """The marked blocks of a page, each checked for its form (DocsError naming the page and line)."""
    text = page.read_text() if text is None else text
    out = []
    for m in BLOCK.finditer(text):
        b = Block(page=page, line=text.count("\n", 0, m.start()) + 1, body=m["body"], sha=m["sha"])
        for raw in m["head"].splitlines():
            if not raw.strip():
                continue
            key, sep, value = raw.strip().partition(":")
            if not sep or key not in KEYS:
                raise DocsError(f"{b.where}: {raw.strip()!r}: expected one of {', '.join(k + ':' for k in KEYS)}")
            value = value.strip()
            if key == "run":
                b.runs.append(value)
            else:
                setattr(b, key, value)
        if not b.runs:
            raise DocsError(f"{b.where}: a block needs a run: line")
        if b.tier not in TIERS:
            raise DocsError(f"{b.where}: tier {b.tier!r}: one of {', '.join(TIERS)}")
        if b.fence is not None and not re.fullmatch(r"[a-z]*", b.fence):
            raise DocsError(f"{b.where}: fence {b.fence!r}: a code block's language, e.g. text")
        if b.lines is not None:
            try:
                re.compile(b.lines)
            except re.error as exc:
                raise DocsError(f"{b.where}: lines {b.lines!r}: {exc}") from None
        out.append(b)
    opened = text.count("<!-- make docs\n")
    if opened != len(out):
        raise DocsError(f"{page}: {opened} block markers but {len(out)} whole blocks (an end marker missing?)")
    return out


def argv(command: str, out: Path) -> list:
    """A run: line as the argument vector it runs: runout (this Python's ``-m toolkit``) or ``python
    benchmarks/NAME.py`` (this Python); anything else is refused."""
    words = [w.replace("{out}", str(out)) for w in shlex.split(command)]
    if words and words[0] == "runout":
        return [sys.executable, "-m", "toolkit", *words[1:]]
    if len(words) >= 2 and words[0] == "python" and re.fullmatch(r"benchmarks/[a-z_]+\.py", words[1]):
        if not (ROOT / words[1]).is_file():
            raise DocsError(f"{command!r}: no {words[1]}")
        return [sys.executable, *words[1:]]
    raise DocsError(f"{command!r}: a block runs `runout ...` or `python benchmarks/NAME.py ...` only")


def check(block: Block, out: Path = Path("/OUT")) -> list:
    """What is wrong with a block without running it: its hash against its body, its commands against
    runout's parser (and the benchmark's file)."""
    from .cli import parser

    problems = []
    how = "make docs-long" if block.tier == "long" else "make docs"
    if not block.body.strip():
        problems.append(f"{block.where}: its body is empty (never made, or its command gave nothing): run `{how}`")
    elif block.sha != digest(block.body):
        problems.append(f"{block.where}: its body is not what make docs wrote (edited by hand, or never made): "
                        f"run `{how}`")
    for cmd in block.runs:
        try:
            words = argv(cmd, out)
        except DocsError as exc:
            problems.append(f"{block.where}: {exc}")
            continue
        if words[1:3] == ["-m", "toolkit"]:
            try:
                parser().parse_args(words[3:])
            except SystemExit:
                problems.append(f"{block.where}: `{cmd}` is refused by runout's parser")
    return problems


def section(text: str, heading: str) -> str:
    """A Markdown section's text: from the heading named to the next heading of its level or above."""
    lines = text.splitlines(keepends=True)
    for i, ln in enumerate(lines):
        m = re.match(r"(#+) (.*)", ln)
        if m and m[2].strip() == heading:
            level = len(m[1])
            body = []
            for nxt in lines[i + 1:]:
                h = re.match(r"(#+) ", nxt)
                if h and len(h[1]) <= level:
                    break
                body.append(nxt)
            return "".join(body).strip("\n") + "\n"
    raise DocsError(f"no section {heading!r}")


def make(block: Block, out: Path, done: dict, stream=sys.stderr) -> str:
    """Run the block's commands (each once per call of make docs) and return its new body."""
    stdout = ""
    for cmd in block.runs:
        if cmd not in done:
            t0 = time.perf_counter()
            print(f"make docs: {block.where}: {cmd}", file=stream, flush=True)
            # its stderr (progress, warnings) goes on to ours as it comes; its stdout is the block's
            res = subprocess.run(argv(cmd, out), cwd=ROOT, stdout=subprocess.PIPE, stderr=stream, text=True)
            if res.returncode != 0:
                raise DocsError(f"{block.where}: `{cmd}` exited {res.returncode} (its messages are above)")
            done[cmd] = res.stdout
            print(f"make docs:   done in {time.perf_counter() - t0:.0f} s", file=stream, flush=True)
        stdout = done[cmd]
    what = block.take.replace("{out}", str(out))
    if what == "stdout":
        text = stdout
    else:
        path, _, heading = what.partition("§")
        p = Path(path.strip())
        p = p if p.is_absolute() else ROOT / p
        if not p.is_file():
            raise DocsError(f"{block.where}: take {block.take!r}: the commands wrote no {p}")
        text = p.read_text()
        if heading.strip():
            try:
                text = section(text, heading.strip())
            except DocsError as exc:
                raise DocsError(f"{block.where}: take {block.take!r}: {exc}") from None
    if block.lines is not None:
        keep = re.compile(block.lines)
        text = "".join(ln for ln in text.splitlines(keepends=True) if keep.search(ln))
    text = text.strip("\n") + "\n"
    if block.fence is not None:
        text = f"```{block.fence}\n{text}```\n"
    return text


def rewrite(page: Path, bodies: dict, was: str | None = None) -> bool:
    """The page with the bodies of its blocks (by start line) replaced and their hashes renewed;
    written only when something changed. Returns whether it was. ``was``: the page's text when its
    blocks were read; a page edited since is not written (its blocks' lines may have moved)."""
    from .fileio import atomic_write_text

    text = page.read_text()
    if was is not None and text != was:
        raise DocsError(f"{page}: changed while make docs ran: not rewritten (run make docs again)")

    def sub(m):
        line = text.count("\n", 0, m.start()) + 1
        if line not in bodies:      # not made now: as it was, its hash too (a hand edit stays caught)
            return m.group(0)
        body = bodies[line]
        return f"<!-- make docs\n{m['head']}-->\n{body}<!-- end make docs: sha256 {digest(body)} -->"

    new = BLOCK.sub(sub, text)
    if new != text:
        atomic_write_text(page, new)
    return new != text


def main(args=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m toolkit.docs", description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true", help="run nothing: check every block's form, hash and commands")
    ap.add_argument("--list", action="store_true", help="list the blocks and their commands")
    ap.add_argument("--only", default=None, metavar="TEXT",
                    help="make only the blocks whose page path or command holds TEXT")
    ap.add_argument("--keep", default=None, metavar="DIR",
                    help="run the commands in DIR (new or empty) and keep what they wrote, for a look at the whole "
                         "of a study whose sections the blocks take (default: a temporary folder, removed)")
    ap.add_argument("--long", action="store_true",
                    help="make the long blocks too (tier: long, studies of tens of minutes or more: make docs-long)")
    a = ap.parse_args(args)
    try:
        texts = {p: p.read_text() for p in pages()}
        blocks = [b for p, text in texts.items() for b in parse(p, text)
                  if a.only is None or a.only in str(p) or any(a.only in cmd for cmd in b.runs)]
        # --check and --list see every block; making one of the long tier takes --long (with --only too)
        left = [] if a.check or a.list or a.long else [b for b in blocks if b.tier == "long"]
        blocks = [b for b in blocks if b.tier != "long" or not left]
    except DocsError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if a.list:
        for b in blocks:
            print(f"{b.where}: " + " ; ".join(b.runs))
        return 0
    if a.check:
        problems = [p for b in blocks for p in check(b)]
        for p in problems:
            print(p, file=sys.stderr)
        print(f"{len(blocks)} blocks, {len(problems)} problems")
        return 2 if problems else 0
    done: dict = {}
    new: dict = {}
    status = 0
    # the commands run from the repository's root: a relative DIR is the caller's, made absolute once
    keep = Path(a.keep).expanduser().resolve() if a.keep is not None else None
    if keep is not None:
        try:
            if keep.exists() and (not keep.is_dir() or any(keep.iterdir())):
                raise OSError("not a new or empty folder (a study would reuse the runs it finds there)")
            keep.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            print(f"error: --keep {a.keep}: {exc}", file=sys.stderr)
            return 2
    with contextlib.ExitStack() as stack:
        tmp = str(keep) if keep is not None else stack.enter_context(tempfile.TemporaryDirectory(prefix="make-docs-"))
        try:
            for b in blocks:
                new.setdefault(b.page, {})[b.line] = make(b, Path(tmp), done)
        except DocsError as exc:     # the blocks made so far are still written: each stands alone
            print(f"error: {exc}", file=sys.stderr)
            status = 2
    changed = []
    for p, bodies in new.items():
        try:
            if rewrite(p, bodies, texts[p]):
                changed.append(p)
        except DocsError as exc:
            print(f"error: {exc}", file=sys.stderr)
            status = 2
    print(f"make docs: {sum(map(len, new.values()))} of {len(blocks)} blocks made, {len(done)} commands; rewritten: "
          + (", ".join(str(p.relative_to(ROOT) if p.is_relative_to(ROOT) else p) for p in changed) or "none")
          + (f"; {len(left)} long block(s) left as they are ({', '.join(b.where for b in left)}: "
             + ("add --long" if a.only is not None else "make docs-long makes them") + ")" if left else ""))
    return status


if __name__ == "__main__":
    sys.exit(main())
