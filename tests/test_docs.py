"""The docs' registry of generated tables (mpsflow.studies.docs): every doc with numbers is a
target or marked hand-written, marked blocks are replaced exactly, and the cheap targets'
tables equal a fresh run."""

from pathlib import Path

import pytest

from mpsflow.studies import docs

ROOT = Path(__file__).resolve().parents[1]

TEXT = """# Title

Prose before, with a number 1.23 that stays.

<!-- mpsflow-docs:begin table-a -->
| a | b |
|---|---|
| 1 | 2 |
<!-- mpsflow-docs:end table-a -->
Prose between.
<!-- mpsflow-docs:begin table-b -->
old
<!-- mpsflow-docs:end table-b -->

Prose after.
"""


def test_every_doc_is_a_target_or_marked_hand_written():
    covered = {doc for t in docs.TARGETS.values() for doc in t.docs}
    hand = set(docs.HAND_WRITTEN)
    for path in sorted((ROOT / "docs").glob("*.md")) + [ROOT / "README.md"]:
        rel = path.relative_to(ROOT).as_posix()
        assert rel in covered or rel in hand, f"{rel}: no doc target and not marked hand-written"
    # the registry names no doc that is not there
    for doc in covered | {d for d in hand if " (" not in d}:
        assert (ROOT / doc).is_file(), doc


def test_every_declared_block_has_its_markers_in_its_doc():
    for t in docs.TARGETS.values():
        for doc, name in t.blocks:
            assert doc in t.docs, (t.name, doc)
            text = (ROOT / doc).read_text()
            assert name in docs.block_names(text), (t.name, doc, name)
    for path in sorted((ROOT / "docs").glob("*.md")) + [ROOT / "README.md"]:
        docs.block_names(path.read_text())  # every doc's markers pair up


def test_generated_docs_name_their_command_date_and_machine():
    for doc in ("docs/remedies.md", "docs/validation.md"):
        text = (ROOT / doc).read_text()
        block = docs.read_block(text, docs.PROVENANCE)
        target = docs.TARGETS[{"docs/remedies.md": "remedies",
                               "docs/validation.md": "validation"}[doc]]
        assert f"`{target.name}`: `{target.command}`" in block
        assert "cores)" in block


def test_replace_block_changes_only_the_block_and_is_idempotent():
    once = docs.replace_block(TEXT, "table-b", "| x |\n|---|\n| 9 |\n")
    assert docs.read_block(once, "table-b") == "| x |\n|---|\n| 9 |"
    assert docs.read_block(once, "table-a") == docs.read_block(TEXT, "table-a")
    # byte for byte outside the markers
    b0 = TEXT.index("<!-- mpsflow-docs:begin table-b -->")
    assert once[:b0] == TEXT[:b0]
    assert once.endswith("<!-- mpsflow-docs:end table-b -->\n\nProse after.\n")
    assert docs.replace_block(once, "table-b", "| x |\n|---|\n| 9 |\n") == once
    # replacing a block with its own content gives the text back
    assert docs.replace_block(TEXT, "table-a", docs.read_block(TEXT, "table-a")) == TEXT


@pytest.mark.parametrize("text, message", [
    ("<!-- mpsflow-docs:begin a -->\nx\n", "no end"),
    ("x\n<!-- mpsflow-docs:end a -->\n", "without its begin"),
    ("<!-- mpsflow-docs:begin a -->\n<!-- mpsflow-docs:end a -->\n"
     "<!-- mpsflow-docs:begin a -->\n<!-- mpsflow-docs:end a -->\n", "twice"),
    ("<!-- mpsflow-docs:begin a -->\n<!-- mpsflow-docs:begin b -->\n", "inside"),
])
def test_bad_markers_are_refused(text, message):
    with pytest.raises(docs.MarkerError, match=message):
        docs.block_names(text)


def test_a_missing_block_is_an_error_not_an_append():
    with pytest.raises(docs.MarkerError, match="no block 'table-c'"):
        docs.replace_block(TEXT, "table-c", "x")


def test_provenance_keeps_the_other_targets_lines():
    a, b = docs.TARGETS["readme-dam-break"], docs.TARGETS["readme-bench"]
    one = docs.with_provenance(TEXT, a, "2000-01-01")
    assert one.startswith("# Title\n\n<!-- mpsflow-docs:begin docs-provenance -->")
    two = docs.with_provenance(one, b, "2000-01-02")
    block = docs.read_block(two, docs.PROVENANCE)
    assert f"`{a.name}`: `{a.command}`, 2000-01-01" in block
    assert f"`{b.name}`: `{b.command}`, 2000-01-02" in block
    assert docs.machine() in block
    again = docs.with_provenance(two, b, "2000-01-03")
    assert again.count("`readme-bench`:") == 1 and "2000-01-03" in again
    assert docs.with_provenance(again, b, "2000-01-03") == again
    # the provenance block is not a table the check compares
    assert docs.tables(again) == docs.tables(TEXT)


def test_check_leaves_out_the_volatile_columns_only():
    fresh = "| size | particles | ms/step |\n|---|---|---|\n| 1 | 584 | 0.83 |\n"
    slower = fresh.replace("0.83", "2.76")
    assert docs.compare_text(fresh, slower, ("ms/step",)) == []
    assert docs.compare_text(fresh, slower, ()) != []
    other = fresh.replace("584", "585")
    [diff] = docs.compare_text(fresh, other, ("ms/step",))
    assert "585" in diff and "584" in diff


def test_regenerate_into_a_directory_keeps_the_prose(tmp_path):
    """3d-tables into a scratch copy: the blocks are what the repo holds (a fresh run), the
    prose outside the blocks is the repo's byte for byte, and a provenance block is added."""
    written = docs.regenerate(["3d-tables"], out_dir=tmp_path, progress=None)
    assert written["3d-tables"] == [tmp_path / "docs" / "3d.md"]
    new, old = (tmp_path / "docs" / "3d.md").read_text(), (ROOT / "docs" / "3d.md").read_text()
    assert docs.PROVENANCE in docs.block_names(new)
    for name in ("3d-lattice-constants", "3d-particle-counts"):
        assert docs.read_block(new, name) == docs.read_block(old, name)

    def without_provenance(text):  # the block and the blank line after it
        if docs.BEGIN.format(docs.PROVENANCE) not in text:
            return text
        b = text.index(docs.BEGIN.format(docs.PROVENANCE))
        e = text.index(docs.END.format(docs.PROVENANCE)) + len(docs.END.format(docs.PROVENANCE))
        return text[:b] + text[e + 2:]

    # The repo's own doc may carry a provenance block of its last regeneration already.
    assert without_provenance(new) == without_provenance(old)
    assert without_provenance(new) != new
    again = docs.regenerate(["3d-tables"], out_dir=tmp_path, progress=None)
    assert again == written and (tmp_path / "docs" / "3d.md").read_text() == new


def test_cheap_doc_tables_equal_a_fresh_run(tmp_path):
    """CI: the README's dam-break front table (``mpsflow run dam-break``, 1000 steps) and
    docs/gate.md's paper-gate tables (three 0.3 s dam breaks), rerun now, equal what the docs
    hold (docs/3d.md's tables: test_regenerate_into_a_directory_keeps_the_prose)."""
    differences = docs.check(["readme-dam-break", "gate-paper-gate"], work=tmp_path,
                             progress=None)
    assert differences == [], "\n".join(f"{d.target} {d.doc} {d.block}\n{d.detail}"
                                        for d in differences)


def test_unknown_target_is_refused():
    with pytest.raises(KeyError, match="unknown doc targets: nope"):
        docs.regenerate(["nope"], progress=None)
    assert docs.main(["--only", "nope", "--check"]) == 2
