"""Shell completion scripts for ``nhoa-gen``, written from the argparse parser itself.

Subcommands, their options, the choices of options and positionals (``--backend``,
``--target``, ``cache info|clear``) and ``*.toml`` files for the spec come from the parser's
actions, so a new option completes without touching this module. bash is the reference; zsh
runs the bash script through ``bashcompinit``; fish gets its own ``complete`` lines.
"""
from __future__ import annotations

import argparse
import re
from dataclasses import dataclass

SHELLS = ("bash", "zsh", "fish")
PROG = "nhoa-gen"
_WORD = re.compile(r"^[A-Za-z0-9_.:+=-]+$")     # what the scripts interpolate unquoted


@dataclass(frozen=True)
class Option:
    flags: tuple[str, ...]
    help: str
    value: bool                      # takes a value
    choices: tuple[str, ...]         # its values, if a fixed list


@dataclass(frozen=True)
class Command:
    name: str
    help: str
    options: tuple[Option, ...]
    positional: tuple[str, ...] | None   # the first positional's choices; None: a spec file


def _words(items: tuple[str, ...] | list[str]) -> str:
    for item in items:
        assert _WORD.match(item), f"{item!r} cannot be completed safely"
    return " ".join(items)


def _help(action: argparse.Action) -> str:
    return (action.help or "").replace("%%", "%")


def _options(parser: argparse.ArgumentParser) -> tuple[Option, ...]:
    return tuple(Option(tuple(a.option_strings), _help(a), a.nargs != 0,
                        tuple(str(c) for c in a.choices or ()))
                 for a in parser._actions if a.option_strings)


def commands(parser: argparse.ArgumentParser) -> tuple[Command, ...]:
    """The parser's subcommands with their options and first positional."""
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    helps = {a.dest: a.help or "" for a in sub._choices_actions}
    out = []
    for name, p in sub.choices.items():
        positionals = [a for a in p._actions if not a.option_strings]
        first = positionals[0] if positionals else None
        choices: tuple[str, ...] | None = ()
        if first is not None:
            choices = None if first.dest == "spec" else tuple(str(c) for c in first.choices or ())
        out.append(Command(name, helps.get(name, ""), _options(p), choices))
    return tuple(out)


def script(parser: argparse.ArgumentParser, shell: str) -> str:
    """The completion script of ``shell`` (one of :data:`SHELLS`)."""
    if shell == "fish":
        return _fish(parser)
    text = _bash(parser)
    if shell == "zsh":
        return (f"#compdef {PROG}\n# zsh completion for {PROG}: the bash script through "
                f"bashcompinit\n(( $+functions[compdef] )) || {{ autoload -U +X compinit && "
                f"compinit; }}\nautoload -U +X bashcompinit && bashcompinit\n{text}")
    return text


def _bash(parser: argparse.ArgumentParser) -> str:
    top = [f for o in _options(parser) for f in o.flags]
    cmds = commands(parser)
    out = [f"# bash completion for {PROG}: eval \"$({PROG} completion bash)\"",
           "_nhoa_gen_spec() {",
           "    compopt -o filenames 2>/dev/null",
           "    COMPREPLY=($(compgen -f -X '!*.toml' -- \"$1\") $(compgen -d -- \"$1\"))",
           "}",
           "_nhoa_gen() {",
           '    local cur="${COMP_WORDS[COMP_CWORD]}" prev="${COMP_WORDS[COMP_CWORD-1]}" cmd="" i',
           "    COMPREPLY=()",
           "    for ((i = 1; i < COMP_CWORD; i++)); do",
           '        case "${COMP_WORDS[i]}" in -*) ;; *) cmd="${COMP_WORDS[i]}"; break ;; esac',
           "    done",
           '    case "$cmd" in',
           '    "")',
           f'        COMPREPLY=($(compgen -W "{_words([c.name for c in cmds] + top)}" -- "$cur"))',
           "        ;;"]
    for c in cmds:
        out += [f"    {_words([c.name])})", '        case "$prev" in']
        for o in c.options:
            if o.value:
                then = (f'COMPREPLY=($(compgen -W "{_words(o.choices)}" -- "$cur"))'
                        if o.choices else
                        'compopt -o filenames 2>/dev/null; COMPREPLY=($(compgen -f -- "$cur"))')
                out.append(f"        {'|'.join(_words(o.flags).split())}) {then}; return ;;")
        flags = [f for o in c.options for f in o.flags]
        out += ["        esac",
                f'        if [[ "$cur" == -* ]]; then COMPREPLY=($(compgen -W "{_words(flags)}" '
                f'-- "$cur")); return; fi']
        if c.positional is None:
            out.append('        _nhoa_gen_spec "$cur"')
        elif c.positional:
            out.append(f'        COMPREPLY=($(compgen -W "{_words(c.positional)}" -- "$cur"))')
        out.append("        ;;")
    out += ["    esac", "}", f"complete -F _nhoa_gen {PROG}", ""]
    return "\n".join(out)


def _fish_text(text: str) -> str:
    return "'" + text.replace("\\", "\\\\").replace("'", "\\'") + "'"


def _fish(parser: argparse.ArgumentParser) -> str:
    out = [f"# fish completion for {PROG}: {PROG} completion fish | source",
           f"complete -c {PROG} -f"]
    for o in _options(parser):
        out.append(f"complete -c {PROG} -n __fish_use_subcommand {_fish_flags(o)}")
    for c in commands(parser):
        out.append(f"complete -c {PROG} -n __fish_use_subcommand -f -a {_words([c.name])} "
                   f"-d {_fish_text(c.help)}")
        seen = f"-n {_fish_text('__fish_seen_subcommand_from ' + c.name)}"
        if c.positional is None:
            out.append(f"complete -c {PROG} {seen} -F -a '(__fish_complete_suffix .toml)'")
        elif c.positional:
            out.append(f"complete -c {PROG} {seen} -x -a '{_words(c.positional)}'")
        out += [f"complete -c {PROG} {seen} {_fish_flags(o)}" for o in c.options]
    return "\n".join(out) + "\n"


def _fish_flags(o: Option) -> str:
    parts = []
    for flag in o.flags:
        long = flag.startswith("--")
        parts.append(f"-l {_words([flag[2:]])}" if long else f"-s {_words([flag[1:]])}")
    if o.choices:
        parts.append(f"-x -a '{_words(o.choices)}'")
    elif o.value:
        parts.append("-r -F")
    return " ".join(parts) + (f" -d {_fish_text(o.help)}" if o.help else "")
