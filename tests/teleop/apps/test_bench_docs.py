"""The bench's --docs block (teleop/apps/bench/docs.py): the whole bench rewrites it whole, groups
run alone rewrite their own part of it and leave the rest, and prose edited meanwhile is kept."""

from teleop.apps.bench import docs


def test_the_whole_bench_rewrites_the_block_and_a_group_alone_its_own_part(tmp_path):
    page = tmp_path / "page.md"
    page.write_text(f"head\n{docs.DOCS_BEGIN}\nold figures\n{docs.DOCS_END}\ntail\n")

    def run(text):
        return lambda: print(text) or 0

    assert docs.fill(page, run("whole 1")) == 0
    docs.fill(page, run("operator 1"), ("operator",))
    docs.fill(page, run("tls 1"), ("tls",))
    docs.fill(page, run("operator 2"), ("operator",))
    text = page.read_text()
    assert text.startswith("head\n") and text.endswith(f"{docs.DOCS_END}\ntail\n") and "old figures" not in text
    block = text.split(docs.DOCS_BEGIN)[1].split(docs.DOCS_END)[0]
    assert block.index("whole 1") < block.index(docs.PART_BEGIN.format("operator")) < block.index("operator 2") \
        < block.index(docs.PART_BEGIN.format("tls")) < block.index("tls 1")
    assert "operator 1" not in block and block.count(docs.PART_END) == 2
    assert "`python -m teleop.apps.bench --only operator`" in block
    docs.fill(page, run("whole 2"))
    block = page.read_text().split(docs.DOCS_BEGIN)[1]
    assert "whole 2" in block and docs.PART_END not in block and "operator 2" not in block


def test_an_edit_of_the_page_while_the_bench_runs_is_kept(tmp_path):
    page = tmp_path / "page.md"
    page.write_text(f"head\n{docs.DOCS_BEGIN}\nold figures\n{docs.DOCS_END}\ntail\n")

    def run():   # someone edits the page's prose while the figures are being taken
        page.write_text(page.read_text().replace("head\n", "head, edited\n"))
        print("figures")
        return 0

    assert docs.fill(page, run) == 0
    text = page.read_text()
    assert text.startswith("head, edited\n") and "figures" in text and "old figures" not in text
