"""Optional LLM target resolver over an OpenAI-compatible ``/chat/completions`` endpoint.

Why an LLM at all: the rules cover MineDojo's templates and common paraphrases, but free-form
instructions ("the thing that drops ender pearls lives in the end, go get one") need language
understanding. The LLM is only ever an *upgrade*: every failure mode (network, HTTP status,
timeouts, unparsable or inconsistent answers) returns ``None`` so the caller falls back to the
rules, and a reward service keeps working when the model server is down.

The API key is sent as ``Authorization: Bearer <key>`` and is never logged or put in errors.
"""

from __future__ import annotations

import json
import logging
import re
from dataclasses import dataclass
from typing import Any

import httpx

logger = logging.getLogger(__name__)

SYSTEM_PROMPT = """\
You resolve Minecraft (Java 1.11, MineDojo) task instructions for an RL reward that centres ONE \
visible object in the agent's view.
Answer with JSON only: {"target": string or null, "object_centric": true or false}.
Rules:
- object_centric is true when the task is approaching/facing one visible thing: hunting, killing, \
taming, shearing, milking a mob; mining, chopping, harvesting, collecting, finding or exploring \
for a block, plant or structure.
- The target is the thing to walk up to, not the item obtained: beef/leather/milk -> cow; \
mutton/wool -> sheep; porkchop -> pig; feather/egg -> chicken; bone -> skeleton; ender pearl -> \
enderman; blaze rod -> blaze; ghast tear -> ghast; prismarine shard -> guardian; totem of \
undying -> evoker; log/wood -> tree; apple -> oak leaves; sapling -> leaves; cobblestone -> \
stone; coal/iron/gold/diamond/redstone -> the ore (e.g. "iron ore"); reeds/sugar -> sugar cane; \
web -> cobweb; snowball -> snow; flint -> gravel; beetroot seeds -> beetroot; chorus fruit -> \
chorus plant.
- Not object-centric (target null): crafting or smelting ("find material and craft ...", \
"starting from ... tools, craft ..."), building, constructing, making, placing, digging holes, \
travelling, cooking, planting, enchanting, surviving, even when an object is named \
("Build a cow farm", "craft to obtain wool").
- Ignore negated or distractor objects ("don't attack the cow, hunt the sheep" -> sheep) and \
tools or armour ("with a diamond sword").
- target: lowercase, singular, words separated by spaces, Minecraft names \
("zombie pigman", "mooshroom", "iron ore", "tree").
Examples:
"hunt a cow in plains with a diamond sword" -> {"target": "cow", "object_centric": true}
"obtain 8 log in jungle" -> {"target": "tree", "object_centric": true}
"find material and smelt to obtain cooked beef" -> {"target": null, "object_centric": false}
"Explore the world to find village." -> {"target": "village", "object_centric": true}
"""

_FENCE = re.compile(r"```(?:json)?\s*(.*?)```", re.DOTALL | re.IGNORECASE)


@dataclass(frozen=True)
class LLMAnswer:
    """A validated LLM answer: ``target`` is normalised and ``None`` iff not object-centric."""

    target: str | None
    object_centric: bool


def normalise_target(text: str) -> str:
    """Lowercase, ``_``/``-`` → space, drop punctuation and leading articles, collapse spaces."""
    words = re.sub(r"[^a-z0-9 ]+", " ", re.sub(r"[_\-]+", " ", text.lower())).split()
    while words and words[0] in ("a", "an", "the"):
        words.pop(0)
    return " ".join(words)


def parse_answer(content: str) -> LLMAnswer | None:
    """Extract the first JSON object with the expected keys from a chat reply.

    Models wrap JSON in code fences or add prose around it, so this tries fenced blocks first,
    then every ``{`` in the text, and accepts the first object that validates.
    """
    chunks = [m.group(1) for m in _FENCE.finditer(content)] + [content]
    decoder = json.JSONDecoder()
    for chunk in chunks:
        for start in (i for i, ch in enumerate(chunk) if ch == "{"):
            try:
                obj, _ = decoder.raw_decode(chunk, start)
            except ValueError:
                continue
            answer = _validate(obj)
            if answer is not None:
                return answer
    return None


def _validate(obj: Any) -> LLMAnswer | None:
    if not isinstance(obj, dict) or not isinstance(obj.get("object_centric"), bool):
        return None
    target = obj.get("target")
    if target is not None and not isinstance(target, str):
        return None
    if not obj["object_centric"]:
        return LLMAnswer(None, False)
    name = normalise_target(target or "")
    return LLMAnswer(name, True) if name else None  # object-centric needs a target


class LLMResolver:
    """Ask an OpenAI-compatible chat model for the target; ``None`` on any failure.

    Args:
        base_url: API root including the version, e.g. ``http://127.0.0.1:8000/v1``; the
            request goes to ``{base_url}/chat/completions``.
        model: model name sent in the request body.
        api_key: bearer token, or ``None`` for servers without auth.
        timeout_s: total per-request timeout; short, because the caller falls back to rules.
        transport: optional httpx transport (tests, proxies, custom TLS).
    """

    def __init__(
        self,
        base_url: str,
        model: str,
        api_key: str | None,
        timeout_s: float = 10.0,
        transport: httpx.BaseTransport | None = None,
    ) -> None:
        self.url = base_url.rstrip("/") + "/chat/completions"
        self.model = model
        self.timeout_s = timeout_s
        headers = {"Authorization": f"Bearer {api_key}"} if api_key else {}
        self._client = httpx.Client(timeout=timeout_s, headers=headers, transport=transport)

    def __repr__(self) -> str:  # never show the key
        return f"LLMResolver(url={self.url!r}, model={self.model!r}, timeout_s={self.timeout_s})"

    def resolve(self, instruction: str) -> LLMAnswer | None:
        """One chat completion; a validated answer, or ``None`` (logged) when anything fails."""
        body = {
            "model": self.model,
            "temperature": 0,
            "max_tokens": 64,
            "messages": [
                {"role": "system", "content": SYSTEM_PROMPT},
                {"role": "user", "content": instruction},
            ],
        }
        try:
            response = self._client.post(self.url, json=body)
            response.raise_for_status()
            content = response.json()["choices"][0]["message"]["content"]
        except httpx.TimeoutException:
            logger.warning("LLM target resolver timed out after %.1fs; using rules", self.timeout_s)
            return None
        except httpx.HTTPStatusError as exc:
            logger.warning("LLM target resolver got HTTP %d; using rules", exc.response.status_code)
            return None
        except (httpx.HTTPError, ValueError, KeyError, IndexError, TypeError) as exc:
            logger.warning("LLM target resolver failed (%s); using rules", type(exc).__name__)
            return None
        answer = parse_answer(content) if isinstance(content, str) else None
        if answer is None:
            logger.warning("LLM target resolver returned no usable JSON answer; using rules")
        return answer

    def close(self) -> None:
        """Release the HTTP connection pool."""
        self._client.close()
