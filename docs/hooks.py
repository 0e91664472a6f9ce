"""MkDocs hooks: the pages that are made from another source when the site is built.

- `index.md` holds `{{ readme }}`: the README, its links into docs/ made relative to the site.
- `benchmarks.md` holds `{{ bench RUN/NAME }}`: the tables of `worldplan bench NAME` in the
  checked-in run RUN of `make bench` (docs/data/bench/RUN/NAME.md, written beside its JSON
  by the command itself), so that the page shows one run's tables as that run printed them.
- `reference/settings.md` holds `{{ settings }}`: one table per section of the agent's
  creation body, rendered from openapi/openapi.json (every field, its default, what it
  accepts and its description), so that the reference is the contract and cannot drift from
  it (the tests check openapi.json against the app).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

TOP = Path(__file__).parents[1]
SPEC = TOP / "openapi" / "openapi.json"
ROOT = "AgentCreate"
BENCH = TOP / "docs" / "data" / "bench"


def on_page_markdown(markdown: str, page, config, files) -> str:  # noqa: ARG001 - MkDocs' API
    if "{{ readme }}" in markdown:
        readme = (TOP / "README.md").read_text().replace("](docs/", "](")
        markdown = markdown.replace("{{ readme }}", readme)
    markdown = re.sub(
        r"\{\{ bench ([a-z0-9_/-]+) \}\}",
        lambda found: (BENCH / f"{found.group(1)}.md").read_text(),
        markdown,
    )
    if "{{ settings }}" in markdown:
        reference = settings_reference(json.loads(SPEC.read_text()))
        markdown = markdown.replace("{{ settings }}", reference)
    return markdown


def settings_reference(spec: dict) -> str:
    """Markdown tables of the creation body's fields, its sections after it."""
    schemas = spec["components"]["schemas"]
    root = schemas[ROOT]
    parts = [_table("The agent", root, schemas)]
    for name, prop in root["properties"].items():
        section = _reference(prop)
        if section:
            parts.append(
                _table(f"`{name}`: {prop.get('description', '')}", schemas[section], schemas)
            )
    return "\n\n".join(parts)


def _table(title: str, schema: dict, schemas: dict) -> str:
    rows = [
        f"## {title}",
        "",
        "| setting | default | accepts | description |",
        "|---|---|---|---|",
    ]
    for name, prop in schema["properties"].items():
        section = _reference(prop)
        default = "(below)" if section else _default(prop, name in schema.get("required", []))
        accepts = f"the `{name}` section below" if section else _accepts(prop, schemas)
        description = prop.get("description", "").replace("|", "\\|").replace("\n", " ")
        rows.append(f"| `{name}` | {default} | {accepts} | {description} |")
    return "\n".join(rows)


def _reference(prop: dict) -> str | None:
    ref = prop.get("$ref") or next((p["$ref"] for p in prop.get("allOf", []) if "$ref" in p), None)
    return ref.rsplit("/", 1)[-1] if ref else None


def _default(prop: dict, required: bool) -> str:
    if required:
        return "required"
    if "default" not in prop:
        return "depends (see description)"
    return f"`{json.dumps(prop['default'])}`"


def _accepts(prop: dict, schemas: dict) -> str:
    if "anyOf" in prop:
        options = [_accepts(p, schemas) for p in prop["anyOf"]]
        return " or ".join(o for o in options if o)
    if "enum" in prop:
        return ", ".join(f"`{json.dumps(v)}`" for v in prop["enum"])
    kind = prop.get("type")
    if kind == "null":
        return "`null`"
    if kind == "boolean":
        return "`true`, `false`"
    if kind == "array":
        items = prop.get("items", {})
        item = f"`{_reference(items)}` objects" if _reference(items) else _accepts(items, schemas)
        length = _range(prop.get("minItems"), prop.get("maxItems"), None, None)
        return f"a list of {length or 'any number of'} items, each {item}"
    if kind in ("integer", "number"):
        bounds = _range(
            prop.get("minimum"),
            prop.get("maximum"),
            prop.get("exclusiveMinimum"),
            prop.get("exclusiveMaximum"),
        )
        word = "an integer" if kind == "integer" else "a number"
        return f"{word} {bounds}".strip()
    if kind == "string":
        return f"a string matching `{prop['pattern']}`" if "pattern" in prop else "a string"
    return ""


def _range(low, high, low_open, high_open) -> str:
    def show(value) -> str:
        return f"{value:g}" if isinstance(value, float) else str(value)

    parts = []
    if low is not None:
        parts.append(f"≥ {show(low)}")
    if low_open is not None:
        parts.append(f"> {show(low_open)}")
    if high is not None:
        parts.append(f"≤ {show(high)}")
    if high_open is not None:
        parts.append(f"< {show(high_open)}")
    return ", ".join(parts)
