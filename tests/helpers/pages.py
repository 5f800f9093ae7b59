"""Reading the operator's console page in a browser test (tests/teleop/operator)."""

import re


def shows(page, element_id: str, prefix: str, timeout_ms: float = 10_000) -> None:
    """Wait until the element's text starts with prefix (a selector: the page's policy forbids the
    eval a waiting function would need)."""
    from playwright.sync_api import expect

    expect(page.locator(f"#{element_id}")).to_have_text(re.compile("^" + re.escape(prefix)), timeout=timeout_ms)
