"""
The generated sections of the documentation's pages that a study's own report writes (the BDQN page's corrective
sections): :func:`rewrite_section` replaces what lies between two marker lines and keeps the rest of the page.
"""

from pathlib import Path


def rewrite_section(page: Path, begin: str, end: str, content: str) -> None:
    """
    Replace the text between the markers ``begin`` and ``end`` of ``page`` by ``content``.

    :param page: The Markdown page
    :param begin: The marker line that opens the section
    :param end: The marker line that closes it
    :param content: The section's new text (without the markers)
    :raises SystemExit: If the page lacks either marker, naming the page and the markers
    """
    text = page.read_text()
    if begin not in text or end not in text:
        raise SystemExit(f"{page} has no generated section ({begin} ... {end})")
    head, rest = text.split(begin, 1)
    _, tail = rest.split(end, 1)
    page.write_text(f"{head}{begin}\n{content}\n{end}{tail}")


__all__ = ["rewrite_section"]
