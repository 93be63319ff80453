"""The config reference page, generated from the code so that it cannot drift from it.

`config_reference_markdown()` reads the declared keys of every section (`mmjax.config.SECTION_KEYS`:
each key's kind, default, choices, unit and meaning, declared once beside its check in
`mmjax.config.schema.SCHEMA`, `mmjax.config.tune.TUNE_SCHEMA`, `mmjax.config.worst.WORST_SCHEMA` and
`SENSITIVITY_SCHEMA`, `mmjax.config.rare.RARE_SCHEMA`, `mmjax.config.sweep.SWEEP_KEYS` and
`AXIS_KEYS`), the uncertainty families (`mmjax.engine.sampling`) and every registered controller and
observer (`mmjax.core.law.CONTROLLERS`, `OBSERVERS`) and returns the page
as markdown. MkDocs runs this file as a hook (``hooks:`` in mkdocs.yml): `on_files` adds the page
as ``configs.md`` (generated, never written into docs/). Run it as a script to print the page.
"""

from __future__ import annotations

import json
import math
import re

PAGE = "configs.md"  # where the page appears in the site (mkdocs.yml's nav names it)

# the short kinds of the tune, worst and sensitivity schemas, in words
_SHORT_KINDS = {
    "list": "list of strings (parameter names)",
    "bool": "boolean",
    "str": "string",
    "int": "positive integer",
    "int0": "non-negative integer",
    "pos": "positive float",
    "nonneg": "non-negative float",
    "vec_nonneg": "non-negative float or list of n non-negative floats",
}


def cell(text) -> str:
    """Text safe in a markdown table cell: pipes escaped, and outside code spans ``<name>`` shown, not read as
    HTML."""
    parts = str(text).replace("|", "\\|").replace("\n", " ").split("`")
    parts[::2] = [s.replace("<", "&lt;").replace(">", "&gt;") for s in parts[::2]]
    return "`".join(parts)


def _value(v) -> str:
    """A default as it is written in TOML (inline code), or *unset*."""
    if v is None:
        return "*unset*"
    if isinstance(v, bool):
        return "`true`" if v else "`false`"
    if isinstance(v, float) and math.isinf(v):
        return "`inf`" if v > 0 else "`-inf`"
    if isinstance(v, str):
        return f'`"{v}"`'
    if isinstance(v, (list, tuple, dict)):
        return f"`{json.dumps(v, ensure_ascii=False)}`"
    return f"`{v!r}`"


def _choices(choices, registries) -> str:
    if choices is None:
        return ""
    if isinstance(choices, str):  # the name of a registry: "models", "controllers", "observers"
        names = sorted(registries[choices])
        return f"a registered {choices[:-1]}: " + ", ".join(f"`{n}`" for n in names)
    return ", ".join(f"`{c}`" for c in choices)


def _schema_table(section: str, schema: dict, registries) -> list[str]:
    """The keys of one section: name, unit, meaning, kind, default and allowed values, from their `Key`."""
    lines = ["| key | unit | meaning | kind | default | allowed |", "|---|---|---|---|---|---|"]
    for name, key in schema.items():
        kind = _SHORT_KINDS.get(key.kind, key.kind)
        if name.endswith("seed") and kind == "positive integer":  # as check_value: a seed may be 0
            kind = "non-negative integer"
        cells = (
            f"`{section}.{name}`",
            key.unit,
            key.meaning,
            kind,
            _value(key.default),
            _choices(key.choices, registries),
        )
        lines.append("| " + " | ".join(cell(c) for c in cells) + " |")
    return lines


def _rst_to_md(text: str) -> str:
    return text.replace("``", "`")


def _docstring_part(doc: str, start: str, stop: str | None = None) -> str:
    """The lines of `doc` from the one starting with `start` (excluded) to the one starting with `stop`."""
    lines = doc.splitlines()
    i = next(j for j, line in enumerate(lines) if line.startswith(start))
    rest = lines[i + 1 :]
    if stop is not None:
        rest = rest[: next((j for j, line in enumerate(rest) if line.startswith(stop)), len(rest))]
    return "\n".join(rest).strip("\n")


def _law_section(law, kind: str) -> list[str]:
    out = [f"### `{law.name}`", ""]
    if law.doc:
        out += [f"{law.doc[0].upper()}{law.doc[1:]}.", ""]
    condition = getattr(law, "condition", "")
    if condition:
        out += [f"Stability condition: {condition}.", ""]
    if law.tune_default:
        out += ["`tune.gains` by default: " + ", ".join(f"`{n}`" for n in law.tune_default) + ".", ""]
    if law.options:
        out += ["| option | default | allowed | description |", "|---|---|---|---|"]
        for o in law.options:
            allowed = ", ".join(f"`{c}`" for c in o.choices)
            out.append(f"| `{kind}.{o.name}` | {_value(o.default)} | {allowed} | {cell(o.doc)} |")
        out.append("")
    if law.params:
        out += ["| parameter | default | unit | values | description |", "|---|---|---|---|---|"]
        for p in law.params:
            default = "derived" if p.derived else _value(p.default)
            values = f"{p.sign}, {'per channel' if p.per_channel else 'scalar'}, {'' if p.tunable else 'not '}tunable"
            out.append(f"| `{kind}.{p.name}` | {default} | {cell(p.unit)} | {values} | {cell(p.doc)} |")
        out.append("")
    else:
        out += ["No parameters.", ""]
    return out


def config_reference_markdown() -> str:
    """The config reference page (markdown), read from the schemas and the registered laws."""
    import mmjax  # noqa: F401  (registers the shipped models, controllers and observers)
    from mmjax.config import SCHEMA, SECTION_KEYS
    from mmjax.config import sweep as sweep_cfg
    from mmjax.config.marginals import DISTRIBUTIONS
    from mmjax.config.schema import PRIMARY_KEY
    from mmjax.core.law import CONTROLLERS, OBSERVERS
    from mmjax.core.models import MODELS
    from mmjax.engine import sampling

    registries = {"models": MODELS, "controllers": CONTROLLERS, "observers": OBSERVERS}
    out = [
        "---",
        "hide: [navigation]",  # the site's menu off this page: its tables take the width (its own contents stay)
        "---",
        "",
        "# Config reference",
        "",
        "Generated from the code when the site is built (`docs/gen_config_reference.py`), so it lists exactly",
        "what validation accepts, with each key's unit (— where it has none: a ratio, a count, a name or a",
        "switch) and meaning. Every job takes a TOML config (default: the paper's scenario) and",
        "`--set section.key=value` overrides; `mmjax config CONFIG` prints the resolved config with every",
        "default filled in. Unknown keys and values of the wrong kind are refused with the key and what is",
        'allowed. A *per-channel* value ("list of n") takes one number for all channels or a list of n',
        "numbers, one per channel of the model. *unset* marks a default resolved from elsewhere:",
        "`initial.pose` starts on the reference (or at the model's initial pose), `tune.gains` is the",
        "laws' own choice (their sections below), and the `horizon` and `transient` of `[tune]` and",
        "`[worst]` are those of `[simulation]` (the transient at most half the horizon).",
        "",
        "## Sections",
        "",
    ]
    shorthand = ", ".join(f"`--set {s}=...` sets `{s}.{k}`" for s, k in PRIMARY_KEY.items())
    out += [f"Shorthands: {shorthand}.", ""]
    for section, schema in SCHEMA.items():
        out += [f"### `[{section}]`", ""]
        if section == "controller":
            out += [
                "The law's own options and parameters come on top of these keys: see",
                "[Control laws](#control-laws).",
                "",
            ]
        if section == "observer":
            out += ["The observer's own parameters come on top of this key: see [Observers](#observers).", ""]
        out += [*_schema_table(section, schema, registries), ""]

    out += [
        "### `[uncertainty]`",
        "",
        "What each Monte Carlo sample draws (from `mmjax.engine.sampling`). Distributions of a physical",
        "parameter: " + ", ".join(f"`{d}`" for d in DISTRIBUTIONS) + ". A key without a default is not drawn.",
        "",
        *_schema_table("uncertainty", SECTION_KEYS["uncertainty"], registries),
        "",
    ]
    for table in [s for s in SECTION_KEYS if s.startswith("uncertainty.")]:
        out += [f"Keys of `[{table}]`:", "", *_schema_table(table, SECTION_KEYS[table], registries), ""]
    out += [
        "How each family is drawn:",
        "",
        _rst_to_md(_docstring_part(sampling.__doc__, "Families")),
        "",
    ]

    out += [
        "### `[sweep]`",
        "",
        *_schema_table("sweep", SECTION_KEYS["sweep"], registries),
        "",
        "The keys of each `[[sweep.axes]]` table:",
        "",
        *_schema_table("sweep.axes", SECTION_KEYS["sweep.axes"], registries),
        "",
        "Designs: "
        + ", ".join(f"`{d}`" for d in sweep_cfg.DESIGNS)
        + "; axis scales: "
        + ", ".join(f"`{s}`" for s in sweep_cfg.SCALES)
        + ".",
        "Default statistics: " + ", ".join(f"`{s}`" for s in sweep_cfg.DEFAULT_STATISTICS) + ".",
        "",
        "An axis is any parameter of the configured law or observer (see below), or an uncertainty scale:",
        "",
        "| scale | meaning |",
        "|---|---|",
        *(f"| `{name}` | {cell(text)} |" for name, text in sweep_cfg.SCALE_DESCRIPTIONS.items()),
        "",
        "An example with every key (from `mmjax.config.sweep`):",
        "",
        "```toml",
        re.sub(r"(?m)^    ", "", _docstring_part(sweep_cfg.__doc__, "TOML::", "Statistics")).strip("\n"),
        "```",
        "",
        _rst_to_md(_docstring_part(sweep_cfg.__doc__, "TOML::").split("\n\n", 1)[1].split("\n\n")[0]),
        "",
    ]

    for name, what in (
        ("tune", "gradient tuning of the law's parameters (`mmjax tune`)"),
        ("worst", "the worst case in the `[uncertainty]` box (`mmjax worst`)"),
        ("sensitivity", "sensitivity analysis (`mmjax sensitivity`)"),
        ("rare", "rare failure probabilities of `mc.failure` (`mmjax rare`)"),
        ("verify", 'the sequential decision of "P(failure) < bound" (`mmjax verify`)'),
    ):
        out += [
            f"### `[{name}]`",
            "",
            f"Settings of {what}.",
            "",
            *_schema_table(name, SECTION_KEYS[name], registries),
            "",
        ]

    out += [
        "## Control laws",
        "",
        '`[controller] law = "<name>"` picks one; its options and parameters are keys of `[controller]`.',
        "A *derived* default is computed from the law's other values and the nominal model at the initial",
        "state when the key is left unset.",
        "",
    ]
    for law in CONTROLLERS.values():
        out += _law_section(law, "controller")
    out += ["## Observers", "", '`[observer] kind = "<name>"` picks one; its parameters are keys of `[observer]`.', ""]
    for obs in OBSERVERS.values():
        out += _law_section(obs, "observer")
    return "\n".join(out).rstrip("\n") + "\n"


def on_files(files, config):
    """MkDocs hook: add the generated page to the site."""
    from mkdocs.structure.files import File

    files.append(File.generated(config, PAGE, content=config_reference_markdown()))
    return files


if __name__ == "__main__":
    print(config_reference_markdown(), end="")
