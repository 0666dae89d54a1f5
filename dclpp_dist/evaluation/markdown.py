"""Markdown tables, as the report and its sections write them."""

from __future__ import annotations


def table(head: list[str], lines: list[list[str]], align: str = "") -> str:
    """A GitHub Markdown table; `align` is the separator row without its outer bars (default:
    the first column left, the others right)."""
    align = align or ":---" + "|---:" * (len(head) - 1)
    return (
        "\n".join(
            ["| " + " | ".join(head) + " |", "|" + align + "|"]
            + ["| " + " | ".join(cells) + " |" for cells in lines]
        )
        + "\n"
    )
