"""A real browser for the console's tests: Debian's chromium, driven by Playwright (which cannot
download its own here), one per module; each page in a context of its own."""

from pathlib import Path

import pytest

CHROMIUM = "/usr/bin/chromium"


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    if not Path(CHROMIUM).exists():
        pytest.fail(f"{CHROMIUM} missing: install Debian's chromium (apt-get install chromium)")
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox", "--autoplay-policy=no-user-gesture-required"])
        yield b
        b.close()


@pytest.fixture
def open_page(browser):
    """open_page(url, init_script=None, context=None): a page in a new context (or in `context`,
    a dict of its options: ignore_https_errors for a console on TLS), closed after the test (an
    open page keeps drawing)."""
    contexts = []

    def open_(url, init_script=None, **context):
        contexts.append(browser.new_context(**context))
        page = contexts[-1].new_page()
        if init_script:
            page.add_init_script(init_script)
        page.goto(url)
        return page

    yield open_
    for c in contexts:
        c.close()

