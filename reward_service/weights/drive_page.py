"""Read the HTML pages a file host answers instead of the file (Google Drive's, above all).

Drive answers a scripted download of a large file (the official ``attn.pth`` is one) with a
"can't scan this file for viruses" page whose ``<form id="download-form">`` must be submitted to
get the bytes, and, when a file was downloaded too often, with a quota page. Both are recognised
here by their content, never by the host name, so mirrors and proxies that pass Drive's pages
through behave the same, and a loopback server that mimics Drive exercises this very code.

Why not ``gdown`` (what COPL's own script uses): it only follows the confirmation when the URL's
host is ``drive.google.com``/``docs.google.com``, which no loopback test can reach, and it brings
``requests`` and BeautifulSoup next to the ``httpx`` client whose resume and md5 checks we keep.
The page needs no more than the standard library's :mod:`html.parser`.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from html.parser import HTMLParser
from urllib.parse import urljoin

DOWNLOAD_FORM_ID = "download-form"
QUOTA_PHRASE = "too many users have viewed or downloaded this file recently"
# What a checkpoint never starts with: torch files begin with a zip (PK) or pickle header.
_HTML_STARTS = (b"<!doctype html", b"<html", b"<head", b"<body", b"<form", b"<meta")
_SUBMITTED_INPUT_TYPES = {"hidden", "text", ""}


@dataclass(frozen=True)
class DownloadForm:
    """The confirmation form: where to send it and the fields a browser would send."""

    action: str  # absolute URL
    fields: dict[str, str]


@dataclass(frozen=True)
class HostPage:
    """What an HTML answer says, as far as downloading is concerned.

    Attributes:
        title: the page's ``<title>`` (for error messages), empty if none.
        download_form: the "download anyway" form of a virus-scan interstitial, if any.
        quota_exceeded: the host refuses the file for now (Drive's "too many users" page).
    """

    title: str
    download_form: DownloadForm | None
    quota_exceeded: bool


def looks_like_html(head: bytes) -> bool:
    """Whether the first bytes of a body are an HTML document rather than a binary file."""
    start = head[:512].lstrip(b"\xef\xbb\xbf \t\r\n").lower()
    return start.startswith(_HTML_STARTS)


def read_host_page(html: str, page_url: str) -> HostPage:
    """Parse an HTML answer; relative form actions are resolved against ``page_url``.

    Example:
        >>> page = read_host_page(
        ...     '<form id="download-form" action="/download" method="get">'
        ...     '<input type="hidden" name="id" value="abc">'
        ...     '<input type="hidden" name="confirm" value="t"></form>',
        ...     "https://files.example/uc?id=abc",
        ... )
        >>> page.download_form
        DownloadForm(action='https://files.example/download', fields={'id': 'abc', 'confirm': 't'})
    """
    parser = _PageParser()
    parser.feed(html)
    parser.close()
    text = re.sub(r"\s+", " ", " ".join(parser.text)).lower()
    form = None
    if parser.form_action is not None:
        form = DownloadForm(urljoin(page_url, parser.form_action), dict(parser.form_fields))
    return HostPage(
        title=re.sub(r"\s+", " ", "".join(parser.title)).strip(),
        download_form=form,
        quota_exceeded=QUOTA_PHRASE in text,
    )


class _PageParser(HTMLParser):
    """Collects the title, the visible text and the download form's named inputs."""

    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.title: list[str] = []
        self.text: list[str] = []
        self.form_action: str | None = None
        self.form_fields: list[tuple[str, str]] = []
        self._in_title = False
        self._in_form = False

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        values = {name: value or "" for name, value in attrs}
        if tag == "title":
            self._in_title = True
        elif tag == "form" and values.get("id") == DOWNLOAD_FORM_ID and self.form_action is None:
            self._in_form = True
            self.form_action = values.get("action", "")
        elif tag == "input" and self._in_form and values.get("name") and _submitted(values):
            self.form_fields.append((values["name"], values.get("value", "")))

    def handle_endtag(self, tag: str) -> None:
        if tag == "title":
            self._in_title = False
        elif tag == "form":
            self._in_form = False

    def handle_data(self, data: str) -> None:
        (self.title if self._in_title else self.text).append(data)


def _submitted(values: dict[str, str]) -> bool:
    # The fields a browser sends with the form: named hidden/text inputs (Drive's "Download
    # anyway" button has no name; buttons are sent only when clicked).
    return values.get("type", "").lower() in _SUBMITTED_INPUT_TYPES
