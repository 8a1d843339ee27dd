"""The CLI's argument parser class and ``serve``'s examples: errors a newcomer can act on.

argparse hands a subcommand's unknown flags up to the top-level parser, which prints the
top-level usage and no hint (``serve --chekpoint``: "unrecognized arguments"). Here the
subcommand's own parser refuses them, with its usage and the closest flag it knows.
"""

from __future__ import annotations

import argparse
import difflib
from collections.abc import Sequence
from typing import Any

__all__ = ["SERVE_EXAMPLES", "SERVE_USAGE", "CommandParser"]

SERVE_USAGE = "reward-service serve [options]   (every option: --help)"

SERVE_EXAMPLES = """\
examples:
  # try it: the tiny synthetic twin, ready in seconds (untrained weights, says so)
  reward-service serve --checkpoint synthetic:0 --model-preset tiny --port 8000
  # the real MineCLIP/COPL reward (first: reward-service weights fetch)
  reward-service serve --port 8000
  # an OpenCLIP ViT for other first-person games (the openclip extra)
  reward-service serve --backend openclip:ViT-B-16 --checkpoint pretrained:openai --port 8001

Every option is also an environment variable (REWARD_SERVICE_<NAME>); flags win.
"""


class CommandParser(argparse.ArgumentParser):
    """An :class:`argparse.ArgumentParser` whose subcommands refuse unknown arguments themselves
    (exit 2, their usage, "did you mean --checkpoint?") instead of the top level's bare usage."""

    def parse_known_args(  # type: ignore[override]
        self, args: Sequence[str] | None = None, namespace: Any = None
    ) -> tuple[argparse.Namespace, list[str]]:
        parsed, extras = super().parse_known_args(args, namespace)
        if extras and " " in self.prog:  # a subcommand ("reward-service serve"), not the top
            self.error(self.unknown_arguments_message(extras))
        return parsed, extras

    def unknown_arguments_message(self, extras: Sequence[str]) -> str:
        known = [s for action in self._actions for s in action.option_strings]
        flags = [extra.split("=", 1)[0] for extra in extras if extra.startswith("--")]
        hints = []
        for flag in flags:
            close = difflib.get_close_matches(flag, known, n=1, cutoff=0.7)
            if close:
                hints.append(
                    f"did you mean {close[0]}" + (f" for {flag}?" if len(flags) > 1 else "?")
                )
        return "; ".join([f"unrecognized arguments: {' '.join(extras)}", *hints])
