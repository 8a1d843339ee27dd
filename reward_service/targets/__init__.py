"""Target resolution: instruction text → the one visible object the focal reward centres.

COPL's focal reward needs a single object word ("cow", "tree", "iron ore"); MineDojo gives
instructions ("obtain 8 log in jungle", "find material and craft to obtain wool"). This package
bridges the two:

* :mod:`.rules`: deterministic resolution from Minecraft knowledge (:mod:`.knowledge`); always
  available and the fallback for everything else, for MineCLIP.
* :mod:`.general`: the same job with no game's lexicon, for other backends (a general CLIP on
  any first-person environment): verbs of approach, pick-up, attack and open, attributes kept
  with their noun, negation, non-object tasks. Its word classes are in :mod:`.general_words`;
  which words can be nouns comes from an English lexicon (:mod:`.pos`, loaded on first use).
* :mod:`.llm`: an optional OpenAI-compatible model for free-form text; any failure falls back
  to the rules, so the service never depends on it.
* :class:`TargetResolver`: the entry point, with explicit-target override, input validation
  and a bounded LRU cache (an environment resolves the same few prompts over and over).
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal, get_args

from ..errors import InvalidInputError, NotObjectCentricError
from ..options import MAX_INSTRUCTION_CHARS, Domain, normalize_word
from . import pos
from .general import resolve_general
from .rules import resolve_rules

__all__ = [
    "DOMAINS",
    "Domain",
    "LLMAnswer",
    "LLMResolver",
    "Resolution",
    "Resolver",
    "TargetResolver",
]

Source = Literal["explicit", "rules", "llm"]
DOMAINS: tuple[Domain, ...] = get_args(Domain)

Resolver = Literal["explicit", "rules-minecraft", "rules-general", "llm"]
"""Who answered, as ``/v1/targets`` reports it: the caller, one of the rule sets, or the LLM."""
_RULES = {"minecraft": resolve_rules, "general": resolve_general}

if TYPE_CHECKING:
    from .llm import LLMAnswer, LLMResolver


def __getattr__(name: str) -> Any:
    """``LLMResolver`` and ``LLMAnswer`` load with their HTTP client (httpx) on first use: the
    engine and the rules need neither (``tests/test_layering.py``)."""
    if name in ("LLMAnswer", "LLMResolver"):
        from . import llm

        return getattr(llm, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


@dataclass(frozen=True)
class Resolution:
    """The outcome of resolving one instruction.

    Attributes:
        target: canonical object name (lowercase, singular, spaced), ``None`` when the
            instruction is not object-centric.
        object_centric: whether a focal reward makes sense for this instruction at all.
        source: who decided: the caller (``"explicit"``), the rules or the LLM. Kept so logs
            and metrics can tell a model's guess from a deterministic answer.
        domain: the resolver's rule set, so :attr:`resolver` can say which rules answered.
    """

    target: str | None
    object_centric: bool
    source: Source
    domain: Domain = "minecraft"

    @property
    def resolver(self) -> Resolver:
        """``"explicit"``, ``"llm"``, ``"rules-minecraft"`` or ``"rules-general"``."""
        if self.source != "rules":
            return self.source
        return "rules-general" if self.domain == "general" else "rules-minecraft"


class TargetResolver:
    """Resolve instructions to focal-reward targets, LLM first (if any), rules otherwise.

    Args:
        llm: optional :class:`LLMResolver`; when it fails for an instruction the rules answer
            (``source="rules"``) and that answer is *not* cached, so the LLM is retried later.
        cache_size: maximum cached instructions (LRU); ``0`` disables caching.
        domain: ``"minecraft"`` (MineCLIP: Minecraft knowledge, "obtain beef" → cow) or
            ``"general"`` (any other backend: no game's lexicon).

    Example:
        >>> resolver = TargetResolver()
        >>> resolver.resolve("obtain milk from a cow with an empty bucket")
        Resolution(target='cow', object_centric=True, source='rules', domain='minecraft')
        >>> resolver.resolve("find material and craft to obtain wool")
        Resolution(target=None, object_centric=False, source='rules', domain='minecraft')
        >>> resolver.resolve("hunt a pig", target="Zombie_Pigman").target
        'zombie pigman'
        >>> TargetResolver(domain="general").resolve("go to the red box").resolver
        'rules-general'
    """

    def __init__(
        self, llm: LLMResolver | None = None, cache_size: int = 4096, domain: Domain = "minecraft"
    ) -> None:
        if cache_size < 0:
            raise InvalidInputError(f"cache_size must be >= 0, got {cache_size}")
        if domain not in _RULES:
            raise InvalidInputError(f"domain must be one of {DOMAINS}, got {domain!r}")
        if llm is not None and llm.domain != domain:  # its prompt would speak of another world
            raise InvalidInputError(f"the LLM resolver's domain is {llm.domain}, not {domain}")
        self.domain: Domain = domain
        if domain == "general":
            pos.parts_of_speech("object")  # load the lexicon now, not inside the first request
        self.llm = llm
        self.cache_size = cache_size
        self._cache: OrderedDict[str, Resolution] = OrderedDict()
        self._lock = threading.Lock()

    def resolve(self, instruction: str | None = None, *, target: str | None = None) -> Resolution:
        """Resolve an instruction, or accept the caller's explicit target.

        Args:
            instruction: the task text; required unless ``target`` is given.
            target: an explicit object name; wins over everything (the caller knows best),
                and the instruction is then not even inspected.

        Returns:
            A :class:`Resolution`.

        Raises:
            InvalidInputError: empty/blank explicit target, or a missing, non-string, blank or
                overlong (> ``MAX_INSTRUCTION_CHARS``) instruction.
        """
        if target is not None:
            return Resolution(_explicit(target), True, "explicit", self.domain)
        text = _validated(instruction)
        key = " ".join(text.lower().split())
        with self._lock:
            hit = self._cache.get(key)
            if hit is not None:
                self._cache.move_to_end(key)
                return hit
        result, cacheable = self._compute(text)
        if cacheable and self.cache_size:
            with self._lock:
                self._cache[key] = result
                self._cache.move_to_end(key)
                while len(self._cache) > self.cache_size:
                    self._cache.popitem(last=False)
        return result

    def per_frame(
        self,
        count: int,
        *,
        targets: str | Sequence[str] | None = None,
        instructions: str | Sequence[str] | None = None,
    ) -> list[str]:
        """One target per frame of ``count`` from exactly one of ``targets`` / ``instructions``
        (one for every frame, or one per frame): explicit targets normalised, instructions
        resolved (each distinct one once).

        Raises:
            InvalidInputError: both or neither given, or not one per frame.
            NotObjectCentricError: an instruction names no object to centre on.
        """
        if (targets is None) == (instructions is None):
            raise InvalidInputError("give exactly one of targets or instructions")
        given = targets if targets is not None else instructions
        items = [given] * count if isinstance(given, str) else list(given or [])
        if len(items) != count:
            kind = "targets" if targets is not None else "instructions"
            raise InvalidInputError(f"got {len(items)} {kind} for {count} frames")
        resolved: dict[str, str] = {}
        out = []
        for index, item in enumerate(items):
            if targets is not None:
                field = "target" if isinstance(given, str) else f"targets[{index}]"
                out.append(normalize_word(item, field=field))
                continue
            if item not in resolved:
                resolution = self.resolve(item)
                if not resolution.object_centric or resolution.target is None:
                    raise NotObjectCentricError(
                        f"instruction {item!r} is not object-centric (no object to approach); "
                        "a focal reward would be meaningless — pass an explicit target instead",
                        details={"instruction": item, "index": index},
                    )
                resolved[item] = resolution.target
            out.append(resolved[item])
        return out

    def cache_info(self) -> dict[str, int]:
        """Current and maximum cache size (for metrics and tests)."""
        with self._lock:
            return {"size": len(self._cache), "max_size": self.cache_size}

    def cache_clear(self) -> None:
        """Forget every cached resolution (e.g. after swapping the LLM)."""
        with self._lock:
            self._cache.clear()

    def _compute(self, text: str) -> tuple[Resolution, bool]:
        if self.llm is not None:
            answer = self.llm.resolve(text)
            if answer is not None:
                return Resolution(answer.target, answer.object_centric, "llm", self.domain), True
        found, object_centric = _RULES[self.domain](text)
        return Resolution(found, object_centric, "rules", self.domain), self.llm is None


def _explicit(target: object) -> str:
    if not isinstance(target, str):
        raise InvalidInputError(f"target must be a string, got {type(target).__name__}")
    if len(target) > MAX_INSTRUCTION_CHARS:
        raise InvalidInputError(f"target is longer than {MAX_INSTRUCTION_CHARS} characters")
    name = " ".join(target.replace("_", " ").lower().split())
    if not name:
        raise InvalidInputError("target is empty: give an object name such as 'cow'")
    return name


def _validated(instruction: object) -> str:
    if instruction is None:
        raise InvalidInputError("give an instruction or an explicit target")
    if not isinstance(instruction, str):
        raise InvalidInputError(f"instruction must be a string, got {type(instruction).__name__}")
    text = instruction.strip()
    if not text:
        raise InvalidInputError("instruction is empty or blank")
    if len(text) > MAX_INSTRUCTION_CHARS:
        raise InvalidInputError(
            f"instruction is {len(text)} characters, more than {MAX_INSTRUCTION_CHARS}",
            details={"length": len(text), "max_length": MAX_INSTRUCTION_CHARS},
        )
    return text
