"""The browser fixture itself sees what a person would: broken images and script errors."""

from __future__ import annotations

import pytest

from tests.browser import broken_images, console_errors

pytestmark = pytest.mark.slow          # a real browser


def test_browser_reports_broken_images_and_console_errors(browser, tmp_path):
    (tmp_path / "ok.svg").write_text('<svg xmlns="http://www.w3.org/2000/svg" width="4" '
                                     'height="4"><rect width="4" height="4"/></svg>')
    page = tmp_path / "page.html"
    page.write_text("<html><body><img src='ok.svg'><img src='missing.png'>"
                    "<script>console.error('boom')</script></body></html>")
    browser.get(page.as_uri())
    assert [src.rsplit("/", 1)[-1] for src in broken_images(browser)] == ["missing.png"]
    errors = console_errors(browser)
    assert any("boom" in e for e in errors) and any("missing.png" in e for e in errors)
