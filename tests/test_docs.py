"""make docs (toolkit.docs): the numbers of README.md and docs/ that a command produces are written by
that command into marked blocks, and a block edited by hand, or naming a command runout no longer
takes, is caught without running anything."""
from __future__ import annotations

from pathlib import Path

import pytest

from toolkit import docs


def _page(tmp_path: Path, head: str, body: str = "old\n", sha: str | None = None) -> Path:
    p = tmp_path / "page.md"
    p.write_text(f"# A page\n\nbefore\n<!-- make docs\n{head}-->\n{body}<!-- end make docs: sha256 "
                 f"{sha or docs.digest(body)} -->\nafter\n")
    return p


def test_every_marked_block_of_the_docs_is_as_make_docs_wrote_it():
    # a hand edit inside a block, or a command the parser refuses, would be a number no command gives
    blocks = [b for p in docs.pages() for b in docs.parse(p)]
    assert len(blocks) >= 3
    problems = [p for b in blocks for p in docs.check(b)]
    assert not problems, "\n".join(problems)


def test_a_block_edited_by_hand_is_caught_by_its_hash(tmp_path):
    p = _page(tmp_path, "run: runout --version\n", body="runout 9.9\n", sha=docs.digest("runout 1.0\n"))
    (b,) = docs.parse(p)
    assert any("not what make docs wrote" in m for m in docs.check(b))


@pytest.mark.parametrize("head, words", [
    ("take: stdout\n", "needs a run: line"),
    ("run: runout --version\ncolour: red\n", "expected one of run:"),
    ("run: runout --version\nlines: (\n", "lines '('"),
    ("run: runout --version\nfence: ``` x\n", "a code block's language"),
    ("run: runout --version\ntier: slow\n", "tier 'slow': one of quick, long"),
])
def test_a_malformed_block_is_refused_naming_its_page_and_line(tmp_path, head, words):
    with pytest.raises(docs.DocsError, match=r"page\.md:4: .*" + words.replace("(", r"\(").replace(":", ":")):
        docs.parse(_page(tmp_path, head))


def test_a_block_runs_runout_or_a_benchmark_and_nothing_else(tmp_path):
    # the docs are read by make docs, which runs them: a line of a page must not become any program
    for cmd in ("rm -rf /", "python -c 'print(1)'", "python benchmarks/../x.py", "python benchmarks/nosuch.py"):
        with pytest.raises(docs.DocsError):
            docs.argv(cmd, tmp_path)
    assert docs.argv("runout run s.toml -o {out}/r", tmp_path)[-1] == f"{tmp_path}/r"
    assert docs.argv("python benchmarks/throughput.py --quick", tmp_path)[1].endswith("throughput.py")
    (b,) = docs.parse(_page(tmp_path, "run: runout run --no-such-flag\n"))
    assert any("refused by runout's parser" in m for m in docs.check(b))


def test_a_section_runs_from_its_heading_to_the_next_of_its_level_or_above():
    text = "# T\n## A\na1\n### A.1\na2\n## B\nb\n"
    assert docs.section(text, "A") == "a1\n### A.1\na2\n"
    assert docs.section(text, "B") == "b\n"
    with pytest.raises(docs.DocsError, match="no section 'C'"):
        docs.section(text, "C")


def test_make_docs_writes_what_the_command_gave_and_only_inside_the_block(tmp_path):
    p = _page(tmp_path, "run: runout --version\nlines: ^runout\nfence: text\n")
    (b,) = docs.parse(p)
    body = docs.make(b, tmp_path, {})
    assert body.startswith("```text\nrunout ") and body.endswith("```\n")
    assert docs.rewrite(p, {b.line: body})
    text = p.read_text()
    assert text.startswith("# A page\n\nbefore\n") and text.endswith("-->\nafter\n") and "old" not in text
    (again,) = docs.parse(p)
    assert again.body == body and not [m for m in docs.check(again) if "hash" in m or "make docs wrote" in m]
    assert not docs.rewrite(p, {again.line: body})      # unchanged: not written again


def test_a_command_that_fails_is_named_with_its_exit_status(tmp_path):
    (b,) = docs.parse(_page(tmp_path, "run: runout check /no/such/scene.toml\n"))
    with pytest.raises(docs.DocsError, match=r"page\.md:4: `runout check /no/such/scene.toml` exited 2"):
        docs.make(b, tmp_path, {})


def test_a_block_not_made_keeps_its_hash_so_a_hand_edit_stays_caught(tmp_path):
    # make docs --only remakes some blocks of a page: the others are written back as they were
    p = tmp_path / "page.md"
    made = "runout 1\n"
    p.write_text(f"<!-- make docs\nrun: runout --version\n-->\n{made}<!-- end make docs: sha256 {docs.digest(made)} -->\n"
                 f"<!-- make docs\nrun: runout --help\n-->\nedited by hand\n<!-- end make docs: sha256 {docs.digest('x')} -->\n")
    a, b = docs.parse(p)
    docs.rewrite(p, {a.line: "runout 2\n"})
    a2, b2 = docs.parse(p)
    assert a2.sha == docs.digest("runout 2\n") and b2.sha == docs.digest("x") != docs.digest(b2.body)


def test_an_empty_block_is_never_taken_for_made(tmp_path):
    # a block whose command gave nothing says nothing to a reader, whatever its hash
    (b,) = docs.parse(_page(tmp_path, "run: runout --version\n", body=""))
    assert any("empty" in m for m in docs.check(b))


def test_a_long_block_is_made_only_by_make_docs_long(tmp_path, monkeypatch, capsys):
    # a study of an hour would make every `make docs` an hour: its block waits for `make docs-long`,
    # and --check still sees it
    p = _page(tmp_path, "run: runout --version\ntier: long\n")
    monkeypatch.setattr(docs, "pages", lambda root=None: [p])
    assert docs.main([]) == 0
    assert docs.parse(p)[0].body == "old\n" and "page.md:4: make docs-long makes them" in capsys.readouterr().out
    assert docs.main(["--only", "version"]) == 0 and "add --long" in capsys.readouterr().out
    docs.main(["--check"])      # (its parser calls --version a refusal: it exits) -- the block is seen
    assert "1 blocks," in capsys.readouterr().out
    assert docs.main(["--long"]) == 0
    assert docs.parse(p)[0].body.startswith("runout ")


def test_make_docs_keeps_what_its_commands_wrote_only_when_asked_and_only_in_a_new_folder(tmp_path, monkeypatch,
                                                                                          capsys):
    # --keep DIR: the whole study a block takes a section of stays for a look; a folder in use is refused
    # (a study would reuse the runs it found there); a relative DIR is the caller's, not the repository's
    p = _page(tmp_path, "run: runout new column-collapse {out}/cc --force\ntake: {out}/cc/scene.toml\nlines: ^#\n")
    monkeypatch.setattr(docs, "pages", lambda root=None: [p])
    monkeypatch.chdir(tmp_path)
    assert docs.main(["--keep", "kept"]) == 0
    assert (tmp_path / "kept" / "cc" / "scene.toml").is_file()
    for taken in ("kept", str(p)):
        assert docs.main(["--keep", taken]) == 2
        assert "not a new or empty folder" in capsys.readouterr().err
    assert docs.main([]) == 0 and sorted(x.name for x in tmp_path.iterdir()) == ["kept", "page.md"]
