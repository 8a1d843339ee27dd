"""Optional LLM target resolver over an OpenAI-compatible ``/chat/completions`` endpoint.

Why an LLM at all: the rules cover MineDojo's templates and common paraphrases, but free-form
instructions ("the thing that drops ender pearls lives in the end, go get one") need language
understanding. The LLM is only ever an *upgrade*: every failure mode (network, HTTP status,
timeouts, unparsable or inconsistent answers) returns ``None`` so the caller falls back to the
rules, and a reward service keeps working when the model server is down. A hanging one costs a
request at most the timeout, and a failing one nothing once its circuit opens.

The API key is sent as ``Authorization: Bearer <key>`` and is never logged or put in errors.
"""

from __future__ import annotations

import asyncio
import json
import logging
import re
import ssl
import threading
import time
from collections.abc import Coroutine
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import certifi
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

GENERAL_SYSTEM_PROMPT = """\
You resolve task instructions of a first-person environment (a game, a simulator or a robot's \
camera) for an RL reward that centres ONE visible object in the agent's view.
Answer with JSON only: {"target": string or null, "object_centric": true or false}.
Rules:
- object_centric is true when the task is approaching, facing, reaching, touching, picking up, \
collecting, attacking, shooting, opening or finding one visible thing.
- The target is the thing to walk up to, as the instruction names it; keep its attributes with \
the noun ("go to the red box" -> "red box").
- Not object-centric (target null): surviving, exploring, moving or navigating without a goal \
object, maximising a score, waiting, building or crafting, even when an object is named.
- Ignore negated or distractor objects ("don't touch the wall, go to the door" -> door) and \
tools or weapons ("with the shotgun").
- target: lowercase, singular, words separated by spaces.
Examples:
"pick up the blue ball" -> {"target": "blue ball", "object_centric": true}
"shoot the monster with the pistol" -> {"target": "monster", "object_centric": true}
"survive as long as you can" -> {"target": null, "object_centric": false}
"""
"""The prompt for backends other than MineCLIP: no Minecraft knowledge (the general rules'
counterpart)."""

SYSTEM_PROMPTS = {"minecraft": SYSTEM_PROMPT, "general": GENERAL_SYSTEM_PROMPT}
"""The system prompt of each resolver domain (:data:`reward_service.targets.Domain`)."""

MAX_RESPONSE_BYTES = 256 * 1024
"""A chat answer is a few dozen tokens; a longer body is a broken or hostile server."""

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


class CircuitBreaker:
    """Consecutive-failure circuit: after ``failures`` in a row, stay open for ``open_s``.

    While open, no call is made (the rules answer at once): a dead or hanging LLM costs each
    request nothing instead of a full timeout. After ``open_s`` one failure reopens it (half
    open); a success closes it. Thread-safe: resolutions run on several threads.
    """

    def __init__(self, failures: int, open_s: float) -> None:
        self.failures = failures
        self.open_s = open_s
        self._streak = 0
        self._open_until = 0.0
        self._lock = threading.Lock()

    def allows(self) -> bool:
        with self._lock:
            return time.monotonic() >= self._open_until

    def record(self, ok: bool) -> bool:
        """Count an outcome; ``True`` if this failure opened the circuit."""
        with self._lock:
            if ok:
                self._streak = 0
                return False
            self._streak += 1
            if self._streak < self.failures:
                return False
            self._open_until = time.monotonic() + self.open_s
            self._streak = self.failures - 1  # half open afterwards: one failure reopens
            return True


class LLMResolver:
    """Ask an OpenAI-compatible chat model for the target; ``None`` on any failure.

    A slow or dead LLM must not hold the service's threads. httpx's timeout bounds each read,
    not the whole call, so a server trickling bytes would hold a call for ever; each call
    therefore runs as a coroutine under one ``timeout_s`` deadline, which cancels it (and closes
    its connection) when it passes. At most ``max_concurrent_calls`` run at once: beyond that the
    call is skipped (the rules answer) rather than queued, and after ``circuit_failures``
    failures in a row calls stop for ``circuit_open_s`` (:class:`CircuitBreaker`).

    Args:
        base_url: API root including the version, e.g. ``http://127.0.0.1:8000/v1``; the
            request goes to ``{base_url}/chat/completions``.
        model: model name sent in the request body.
        api_key: bearer token, or ``None`` for servers without auth.
        timeout_s: the most one call may take, connecting to the last byte; short, because
            rules are the fallback.
        transport: optional async httpx transport (tests, proxies, custom TLS).
        max_concurrent_calls: calls in flight at once.
        circuit_failures, circuit_open_s: the circuit breaker (see above).
        domain: ``"minecraft"`` (MineCLIP: the prompt knows Minecraft's drops and names) or
            ``"general"`` (any other backend: a domain-neutral prompt).
    """

    def __init__(
        self,
        base_url: str,
        model: str,
        api_key: str | None,
        timeout_s: float = 10.0,
        transport: httpx.AsyncBaseTransport | None = None,
        *,
        max_concurrent_calls: int = 4,
        circuit_failures: int = 3,
        circuit_open_s: float = 30.0,
        domain: str = "minecraft",
    ) -> None:
        if domain not in SYSTEM_PROMPTS:
            raise ValueError(f"domain must be one of {sorted(SYSTEM_PROMPTS)}, got {domain!r}")
        self.domain = domain
        self.system_prompt = SYSTEM_PROMPTS[domain]
        self.url = base_url.rstrip("/") + "/chat/completions"
        self.model = model
        self.timeout_s = timeout_s
        self.max_concurrent_calls = max_concurrent_calls
        self._headers = {"Authorization": f"Bearer {api_key}"} if api_key else {}
        self._transport = transport
        # Loading the CA bundle is most of the cost of a client; each call makes its own client
        # (its connection must not outlive the call's event loop), so they share one context.
        self._tls = ssl.create_default_context(cafile=certifi.where())
        self._slots = threading.BoundedSemaphore(max_concurrent_calls)
        self.breaker = CircuitBreaker(circuit_failures, circuit_open_s)

    def __repr__(self) -> str:  # never show the key
        return f"LLMResolver(url={self.url!r}, model={self.model!r}, timeout_s={self.timeout_s})"

    def resolve(self, instruction: str) -> LLMAnswer | None:
        """One chat completion within ``timeout_s``; a validated answer, or ``None`` (logged)
        when anything fails, every call slot is busy or the circuit is open."""
        if not self.breaker.allows():
            return None  # logged once, when it opened
        if not self._slots.acquire(blocking=False):
            logger.debug("LLM target resolver: %d calls busy; rules", self.max_concurrent_calls)
            return None
        try:
            answer = _run(self._call(instruction))
        finally:
            self._slots.release()
        if self.breaker.record(answer is not None):
            logger.warning(
                "LLM target resolver failed %d times in a row: rules only for %.0f s",
                self.breaker.failures,
                self.breaker.open_s,
            )
        return answer

    async def _call(self, instruction: str) -> LLMAnswer | None:
        try:
            async with asyncio.timeout(self.timeout_s):
                return await self._request(instruction)
        except TimeoutError:
            logger.warning("LLM target resolver timed out after %.1fs; using rules", self.timeout_s)
            return None

    async def _request(self, instruction: str) -> LLMAnswer | None:
        body = {
            "model": self.model,
            "temperature": 0,
            "max_tokens": 64,
            "messages": [
                {"role": "system", "content": self.system_prompt},
                {"role": "user", "content": instruction},
            ],
        }
        try:
            async with (
                httpx.AsyncClient(
                    timeout=self.timeout_s,
                    headers=self._headers,
                    transport=self._transport,
                    verify=self._tls,
                ) as client,
                client.stream("POST", self.url, json=body) as response,
            ):
                response.raise_for_status()
                data = bytearray()
                async for chunk in response.aiter_bytes():
                    data += chunk
                    if len(data) > MAX_RESPONSE_BYTES:
                        raise ValueError(f"answer longer than {MAX_RESPONSE_BYTES} bytes")
            content = json.loads(data)["choices"][0]["message"]["content"]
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
        """Nothing to release: each call opens and closes its own connection."""


def _run(call: Coroutine[Any, Any, LLMAnswer | None]) -> LLMAnswer | None:
    """Run a call to completion from synchronous code, also where an event loop is running in
    this thread (then on a helper thread, since a loop cannot be nested)."""
    try:
        asyncio.get_running_loop()
    except RuntimeError:
        return asyncio.run(call)
    with ThreadPoolExecutor(1, thread_name_prefix="llm") as helper:
        return helper.submit(asyncio.run, call).result()
