"""The HTML report's table cells, and the page's one script, which sorts the
``table.sortable`` tables (the frames panel's) by their cells' ``data-sort`` keys."""

from __future__ import annotations

import math
from html import escape


def td(text: str, sort: float | str | None = None, cls: str = "", extra: str = "") -> str:
    """A ``<td>``: ``sort`` its sort key (a number, inf as Infinity, or text)."""
    attrs = f' class="{cls}"' if cls else ""
    if sort is not None:
        value = (
            sort
            if isinstance(sort, str)
            else ("Infinity" if math.isinf(sort) else repr(float(sort)))
        )
        attrs += f' data-sort="{escape(str(value))}"'
    return f"<td{attrs}{extra}>{escape(text)}</td>"


SCRIPT = """
(function () {
  function key(cell, numeric) {
    var v = cell.getAttribute("data-sort");
    if (v === null) { v = cell.textContent; }
    if (!numeric) { return v; }
    var x = parseFloat(v);
    return isNaN(x) ? Infinity : x;
  }
  var tables = document.querySelectorAll("table.sortable");
  Array.prototype.forEach.call(tables, function (table) {
    var heads = table.tHead.rows[0].cells;
    Array.prototype.forEach.call(heads, function (th, col) {
      th.addEventListener("click", function () {
        var numeric = th.getAttribute("data-type") === "number";
        var dir = th.getAttribute("aria-sort") === "ascending" ? -1 : 1;
        Array.prototype.forEach.call(heads, function (h) { h.removeAttribute("aria-sort"); });
        th.setAttribute("aria-sort", dir === 1 ? "ascending" : "descending");
        var body = table.tBodies[0];
        var rows = Array.prototype.slice.call(body.rows);
        rows.sort(function (a, b) {
          var x = key(a.cells[col], numeric), y = key(b.cells[col], numeric);
          return (x < y ? -1 : x > y ? 1 : 0) * dir;
        });
        rows.forEach(function (r) { body.appendChild(r); });
      });
    });
  });
})();
"""
