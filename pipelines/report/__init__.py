"""Reports a person reads: a self-contained HTML page and the same content as Markdown.

``HtmlReport`` (``pipelines.report.html``) is the builder every stage uses; it computes nothing and
opens no file.
"""

from __future__ import annotations

from pipelines.report.html import HtmlReport, png_size, render_png

__all__ = ["HtmlReport", "png_size", "render_png"]
