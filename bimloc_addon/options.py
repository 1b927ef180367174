"""A command's options, declared once: its ``add_arguments(p)`` runs against an ``Options`` record, and
both the argparse parser (the CLI) and the project file's checks (``project.py``: names, types, choices,
required options) are built from that record, so neither reads argparse's private state.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field

FLAG_ACTIONS = ("store_true", "store_false")


@dataclass(frozen=True)
class Option:
    """One ``add_argument(*flags, **kwargs)`` call; ``group``: the index of its group in ``Options``."""

    flags: tuple[str, ...]
    kwargs: dict = field(default_factory=dict)
    group: int | None = None

    @property
    def positional(self) -> bool:
        return not self.flags[0].startswith("-")

    @property
    def dest(self) -> str:
        """The attribute argparse stores it under (its rule: ``dest=``, else the first long flag)."""
        if self.positional:
            return self.flags[0]
        if "dest" in self.kwargs:
            return self.kwargs["dest"]
        long = next((f for f in self.flags if f.startswith("--")), self.flags[0])
        return long.lstrip("-").replace("-", "_")

    @property
    def flag(self) -> bool:
        """A switch (store_true/store_false): true or false, no value."""
        return self.kwargs.get("action") in FLAG_ACTIONS

    @property
    def required(self) -> bool:
        if self.positional:
            return self.kwargs.get("nargs") not in ("?", "*")
        return bool(self.kwargs.get("required"))

    @property
    def type(self):
        return self.kwargs.get("type")

    @property
    def choices(self):
        return self.kwargs.get("choices")

    @property
    def help(self) -> str | None:
        return self.kwargs.get("help")

    @property
    def default(self):
        if self.flag:
            return self.kwargs.get("default", self.kwargs["action"] == "store_false")
        return self.kwargs.get("default")

    def expected(self) -> str:
        """What a value must be, in words (for error messages)."""
        if self.flag:
            return "true or false"
        if self.choices:
            return "one of " + ", ".join(map(repr, self.choices))
        kind = {int: "an integer", float: "a number"}.get(self.type, "a string")
        return kind + (f" ({self.help})" if self.help else "")


class _Group:
    def __init__(self, owner: Options, index: int):
        self.owner, self.index = owner, index

    def add_argument(self, *flags, **kwargs) -> None:
        self.owner.options.append(Option(tuple(flags), kwargs, self.index))


class Options:
    """What ``add_arguments(p)`` declares: ``add_argument``, ``add_argument_group`` and
    ``add_mutually_exclusive_group`` are recorded (the argparse calls commands use), nothing else."""

    def __init__(self):
        self.options: list[Option] = []
        self.groups: list[tuple[str, tuple, dict]] = []  # (argparse method, args, kwargs)

    def add_argument(self, *flags, **kwargs) -> None:
        self.options.append(Option(tuple(flags), kwargs))

    def add_argument_group(self, *args, **kwargs) -> _Group:
        self.groups.append(("add_argument_group", args, kwargs))
        return _Group(self, len(self.groups) - 1)

    def add_mutually_exclusive_group(self, **kwargs) -> _Group:
        self.groups.append(("add_mutually_exclusive_group", (), kwargs))
        return _Group(self, len(self.groups) - 1)

    def by_dest(self) -> dict[str, Option]:
        return {o.dest: o for o in self.options}

    def parser(self, prog: str, description: str, **kwargs) -> argparse.ArgumentParser:
        """The argparse parser of these options."""
        parser = argparse.ArgumentParser(prog=prog, description=description, **kwargs)
        groups = [getattr(parser, method)(*args, **kw) for method, args, kw in self.groups]
        for o in self.options:
            (parser if o.group is None else groups[o.group]).add_argument(*o.flags, **o.kwargs)
        return parser


def command_options(module) -> Options:
    """The options a command module's ``add_arguments`` declares."""
    options = Options()
    module.add_arguments(options)
    return options
