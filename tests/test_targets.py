"""Target resolver: instruction text → the one visible object the focal reward centres.

The public benchmark is scored with the README's rule; the other tests pin the behaviours the
benchmark cannot show on its own (templates beyond the public lines, negation, errors, cache)
and exercise the LLM path against a real HTTP server on 127.0.0.1.
"""

from __future__ import annotations

import doctest
import importlib.util
import json
import logging
import random
import re
import subprocess
import sys
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler
from pathlib import Path

import httpx
import pytest

import reward_service.targets as targets_pkg
from bench.eval_targets import FPV_CASES, passes, split_held_out
from reward_service.errors import InvalidInputError
from reward_service.options import MAX_INSTRUCTION_CHARS
from reward_service.targets import (
    LLMResolver,
    Resolution,
    TargetResolver,
    general,
    llm,
    pos,
    rules,
)
from reward_service.targets import general_words as gw
from reward_service.targets.llm import parse_answer
from tests.paths import DATA, REPO
from tests.servers import QuietHTTPServer

CASES = DATA / "target_resolution/public.jsonl"
API_KEY = "sk-test-secret-123"


# The README's scoring rule lives in bench/eval_targets.py (one copy, used by both).


def _load(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


@pytest.fixture(scope="module")
def cases() -> list[dict]:
    return _load(CASES)


@pytest.fixture
def resolver() -> TargetResolver:
    return TargetResolver()


def _rate(results: list[bool]) -> float:
    return sum(results) / len(results)


# --- benchmark --------------------------------------------------------------------------------
def test_targets_public_benchmark_pass_rates(cases: list[dict], resolver: TargetResolver) -> None:
    ok = {id(c): passes(c, *_pred(resolver, c["instruction"])) for c in cases}
    overall = _rate(list(ok.values()))
    oc = _rate([ok[id(c)] for c in cases if c["object_centric"]])
    not_oc = _rate([ok[id(c)] for c in cases if not c["object_centric"]])
    per_category = {
        cat: _rate([ok[id(c)] for c in cases if c["category"] == cat])
        for cat in {c["category"] for c in cases}
    }
    failed = [c["instruction"] for c in cases if not ok[id(c)]]
    # Achieved 100 % on every group; floors leave a little room for deliberate rule changes.
    assert overall >= 0.98, failed
    assert oc >= 0.97, failed
    assert not_oc >= 0.98, failed
    assert min(per_category.values()) >= 0.9, per_category


def _pred(resolver: TargetResolver, text: str) -> tuple[bool, str | None]:
    res = resolver.resolve(text)
    return res.object_centric, res.target


# README "How labels were derived": item → source, checked on MineDojo templates that are not
# (all) in the public file, so the knowledge, not the public lines, is what is tested.
ITEM_SOURCES = {
    "beef": "cow", "milk": "cow", "mutton": "sheep", "wool": "sheep", "porkchop": "pig",
    "chicken": "chicken", "feather": "chicken", "egg": "chicken", "rabbit": "rabbit",
    "bone": "skeleton", "ender pearl": "enderman", "blaze rod": "blaze", "ghast tear": "ghast",
    "prismarine shard": "guardian", "totem of undying": "evoker", "log": "tree",
    "leaves": "leaves", "sapling": "leaves", "apple": "oak leaves", "cobblestone": "stone",
    "coal": "coal ore", "iron ore": "iron ore", "gold ore": "gold ore", "diamond": "diamond ore",
    "redstone": "redstone ore", "reeds": "sugar cane", "web": "cobweb", "snowball": "snow",
    "beetroot": "beetroot", "beetroot seeds": "beetroot", "chorus fruit": "chorus plant",
    "red mushroom": "red mushroom", "brown mushroom": "brown mushroom", "cactus": "cactus",
    "pumpkin": "pumpkin", "wheat": "wheat", "carrot": "carrot", "potato": "potato",
    "vine": "vine", "grass": "grass", "dirt": "dirt", "obsidian": "obsidian",
    "netherrack": "netherrack", "soul sand": "soul sand", "end stone": "end stone",
    "nether wart": "nether wart", "chorus flower": "chorus flower", "chorus plant": "chorus plant",
}  # fmt: skip


@pytest.mark.parametrize(("item", "source"), sorted(ITEM_SOURCES.items()))
def test_targets_harvest_item_sources(resolver: TargetResolver, item: str, source: str) -> None:
    for text in (f"obtain {item}", f"obtain 8 {item} in taiga", f"obtain 8 {item} with iron axe"):
        assert resolver.resolve(text) == Resolution(source, True, "rules"), text


@pytest.mark.parametrize(
    ("text", "target"),
    [
        ("combat a zombie pigman in nether with a diamond sword, shield, and a full suite of "
         "iron armors", "zombie pigman"),
        ("combat a witch in night forest with a iron sword, shield, and a full suite of "
         "diamond armors", "witch"),
        ("hunt a mooshroom in mushroom island", "mooshroom"),
        ("obtain milk from a cows in forest with an empty bucket", "cow"),
        ("shear a sheep with shears and a sheep nearby", "sheep"),
        ("chop trees to obtain log with diamond axe", "tree"),
        ("obtain 8 iron ore with iron pickaxe", "iron ore"),
        ("Explore the world to find ocean monument.", "ocean monument"),
        ("Tame a wild wolf and make it your loyal companion", "wolf"),
        ("Hook a creeper using fishing rod.", "creeper"),
        ("find flint in minecraft", "gravel"),
        ("get leather by killing horses", "horse"),
        ("collect lily pads in the swamp", "lily pad"),
        ("kill a polar bear", "polar bear"),
        ("mine lapis", "lapis"),
        ("hunt a turtle on the beach", "turtle"),  # unknown noun: the noun itself
    ],
)  # fmt: skip
def test_targets_object_centric_examples(resolver: TargetResolver, text: str, target: str) -> None:
    assert resolver.resolve(text) == Resolution(target, True, "rules")


@pytest.mark.parametrize(
    "text",
    [
        "find material and craft to obtain wool",
        "find material and smelt to obtain 8 cooked beef given a furnace and fuels",
        "find material and craft a diamond pickaxe",
        "starting from stone tools, craft and use a golden sword",
        "survive as long as possible given a sword and some food",
        "Build a cow farm.",
        "build a baby mushroom cow statue",
        "Explore the world wearing a carved pumpkin.",
        "Create a giant sculpture of a Creeper",
        "Travel over 1000 blocks by nether portals.",
        "dig a hole",
        "place a carpet",
        "craft a wooden sword",
        "cook beef in a furnace",
        "build a barn for the cows",
        "obtain a crafting table",
    ],
)
def test_targets_non_object_centric(resolver: TargetResolver, text: str) -> None:
    assert resolver.resolve(text) == Resolution(None, False, "rules")


@pytest.mark.parametrize(
    ("text", "target"),
    [
        ("don't attack the cow, hunt the sheep", "sheep"),
        ("after crafting a sword, go hunt a chicken", "chicken"),
        ("hunt the sheep instead of the cow", "sheep"),
        ("ignore the zombies and collect wood", "tree"),
        ("the wolf is friendly, so hunt the rabbit instead", "rabbit"),
        ("before hunting a cow, collect some wood", "tree"),
        ("kill a cow without hurting the pigs", "cow"),
    ],
)
def test_targets_negation_and_noise(resolver: TargetResolver, text: str, target: str) -> None:
    assert resolver.resolve(text).target == target


@pytest.mark.parametrize(
    ("text", "target"),
    [
        ("HUNT_A_PIG", "pig"),
        ("  kill   the   ZOMBIE  ", "zombie"),
        ("Obtain 8 Iron-Ore!!!", "iron ore"),
        ("KILL ENDERMEN", "enderman"),
        ("hunt wolves", "wolf"),
        ("collect potatoes", "potato"),
        ("find a MUSHROOM_COW", "mooshroom"),
    ],
)
def test_targets_formatting(resolver: TargetResolver, text: str, target: str) -> None:
    assert resolver.resolve(text).target == target


# --- domain-independent rules (non-MineCLIP backends) ---------------------------------------
@pytest.fixture
def general_resolver() -> TargetResolver:
    return TargetResolver(domain="general")


@pytest.mark.parametrize("part", ["development", "held-out"])
def test_targets_general_fpv_pass_rates(general_resolver: TargetResolver, part: str) -> None:
    """Issue 17's goal on both halves of fpv_public.jsonl (the rules were written on the
    development lines only; the held-out line numbers were fixed before)."""
    cases = dict(zip(("development", "held-out"), split_held_out(_load(FPV_CASES)), strict=True))
    chosen = cases[part]
    ok = [passes(c, *_pred(general_resolver, c["instruction"])) for c in chosen]
    oc = [k for k, c in zip(ok, chosen, strict=True) if c["object_centric"]]
    failed = [c["instruction"] for k, c in zip(ok, chosen, strict=True) if not k]
    assert _rate(ok) >= 0.9, failed
    assert _rate(oc) >= 0.85, failed


BLIND_SETS = (
    "heldout_r3.jsonl",
    "heldout_r4.jsonl",
    "heldout_r5.jsonl",
    "heldout_r6.jsonl",
    "heldout_r7.jsonl",
    "heldout_r8.jsonl",
)


@pytest.mark.parametrize("name", BLIND_SETS)
def test_targets_general_blind_held_out_sets(general_resolver: TargetResolver, name: str) -> None:
    """Issue 27 item 8: >= 90 % on first-person phrasings written without reading the public
    lines, each committed before the rule change it was first scored on (the data README says
    which later fixes each one saw; the commit messages give every score before and after)."""
    chosen = _load(FPV_CASES.parent / name)
    ok = [passes(c, *_pred(general_resolver, c["instruction"])) for c in chosen]
    failed = [c["instruction"] for k, c in zip(ok, chosen, strict=True) if not k]
    assert len(chosen) >= 44
    assert _rate(ok) >= 0.9, failed


@pytest.mark.parametrize(
    ("text", "target"),
    [
        ("go sit on the couch", "couch"),  # the issue's missed objects
        ("put the ball next to the green box", "ball"),
        ("reach the goal", "goal"),
        ("shoot the zombie you see", "zombie"),  # and its non-noun tails
        ("the robot should walk up to the washing machine", "washing machine"),
        ("get close to the zombie", "zombie"),
        ("shoot the cacodemon", "cacodemon"),  # ViZDoom's words (reward_service/data word table)
        ("pick up the medkit", "medkit"),
        ("kill the zombieman", "zombieman"),
        ("grab the armor", "armor"),
        ("you'll find a lever over there, pull it", "lever"),  # r8's non-noun "youll find"
    ],
)
def test_targets_general_issue_27_examples(
    general_resolver: TargetResolver, text: str, target: str
) -> None:
    assert general_resolver.resolve(text) == Resolution(target, True, "rules", "general")


@pytest.mark.parametrize(
    "text",
    [
        "type hello",
        "look around the room",
        "map the whole maze",
        "move fast as possible",
        "get close",
        "you should walk up",
        "go up",
        "describe what you see",
    ],
)
def test_targets_general_no_object_no_target(general_resolver: TargetResolver, text: str) -> None:
    assert general_resolver.resolve(text) == Resolution(None, False, "rules", "general")


_WORDS = (
    "go walk run get pick shoot kill find reach sit stand put type look move turn should must "
    "can you it what the a my to at up over close next near fast as possible quickly ahead here "
    "around back left right green red big closest door couch zombie ball box room maze goal "
    "hello one and not don't please um"
)


def test_targets_general_never_answers_a_non_noun(general_resolver: TargetResolver) -> None:
    """The invariant behind item 8, on every labelled FPV line and 3000 random word strings:
    a target's head can be a noun (the lexicon says so, or does not know the word), is no
    pronoun or function word, and no auxiliary but the noun "can"; every word of a target is a
    word of the text."""
    rng = random.Random(27)
    texts = [
        c["instruction"] for n in (*BLIND_SETS, FPV_CASES.name) for c in _load(CASES.parent / n)
    ]
    texts += [" ".join(rng.choices(_WORDS.split(), k=rng.randint(1, 7))) for _ in range(3000)]
    closed = gw.PRONOUNS | gw.DETERMINERS | gw.PREPOSITIONS | gw.PARTICLES
    answered = 0
    for text in texts:
        found = general_resolver.resolve(text).target
        if found is None:
            continue
        answered += 1
        head = found.split()[-1]
        assert pos.can_be_noun(head), (text, found)
        assert not pos.is_auxiliary(head) or head in gw.AUX_NOUNS, (text, found)
        assert head not in closed, (text, found)
        words = {general.singular(w) for w in rules.tokenize(text)} | set(rules.tokenize(text))
        assert set(found.split()) <= words, (text, found)
    assert answered > 500  # the strings do name objects often enough to test something


@pytest.mark.slow
@pytest.mark.parametrize(("domain", "loads"), [("minecraft", False), ("general", True)])
def test_targets_lexicon_loads_only_for_the_general_rules(domain: str, loads: bool) -> None:
    """MineCLIP's rules never pay for the English lexicon; the general rules read it lazily."""
    probe = (
        "import sys\nfrom reward_service.targets import TargetResolver\n"
        f"TargetResolver(domain={domain!r}).resolve('go to the red box')\n"
        "print('lemminflect' in sys.modules)"
    )
    out = subprocess.run(
        [sys.executable, "-c", probe], cwd=REPO, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split()[-1] == str(loads)


def test_targets_minecraft_rules_fail_the_fpv_cases(resolver: TargetResolver) -> None:
    """Why the general rules exist: the Minecraft rules answer most of these wrongly."""
    cases = _load(FPV_CASES)
    assert _rate([passes(c, *_pred(resolver, c["instruction"])) for c in cases]) < 0.6


@pytest.mark.parametrize(
    ("text", "target"),
    [
        ("go to the red box", "red box"),  # a shape noun keeps its colour ...
        ("Please grab the purple keys!", "purple key"),
        ("walk to the green door", "door"),  # ... any other noun does not
        ("navigate towards the kitchen table", "kitchen table"),  # noun modifiers stay
        ("pick up the shiny little gem", "gem"),  # adjectives that do not identify go
        ("kill 3 zombies", "zombie"),
        ("eliminate all enemies", "enemy"),
        ("collect boxes", "box"),
        ("your goal is to reach the exit", "exit"),
        ("go find the chair", "chair"),
        ("water the plant", "plant"),  # an unknown imperative verb acts on its object
        ("press the button to open the gate", "button"),  # main clause before purpose
        ("survive by shooting the imps", "imp"),
        ("the red cube", "red cube"),  # no verb: the noun phrase itself
    ],
)
def test_targets_general_object_centric(
    general_resolver: TargetResolver, text: str, target: str
) -> None:
    assert general_resolver.resolve(text) == Resolution(target, True, "rules", "general")


@pytest.mark.parametrize(
    ("text", "target"),
    [
        ("don't shoot the hostage, shoot the terrorist", "terrorist"),
        ("avoid the spikes and touch the flag", "flag"),
        ("find the exit without touching the lava", "exit"),
        ("after opening the door, pick up the red ball", "red ball"),
        ("never open the chest; open the door instead", "door"),
    ],
)
def test_targets_general_negation(general_resolver: TargetResolver, text: str, target: str) -> None:
    assert general_resolver.resolve(text).target == target


@pytest.mark.parametrize(
    "text",
    [
        "survive as long as you can",
        "explore the level",
        "move backward two steps",
        "turn right",
        "Score as many points as possible",
        "open the map menu",
        "never touch the lava",
        "build a wall",
        "wait for the elevator",
    ],
)
def test_targets_general_non_object_centric(general_resolver: TargetResolver, text: str) -> None:
    assert general_resolver.resolve(text) == Resolution(None, False, "rules", "general")


def test_targets_general_knows_no_minecraft(general_resolver: TargetResolver) -> None:
    """Minecraft item knowledge stays with MineCLIP: the same words, read literally."""
    assert TargetResolver().resolve("obtain beef").target == "cow"
    assert general_resolver.resolve("obtain beef").target == "beef"
    assert TargetResolver().resolve("open the refrigerator").object_centric is False
    assert general_resolver.resolve("open the refrigerator").target == "refrigerator"


def test_targets_resolution_names_its_resolver(general_resolver: TargetResolver) -> None:
    assert TargetResolver().resolve("hunt a cow").resolver == "rules-minecraft"
    assert general_resolver.resolve("hunt a cow").resolver == "rules-general"
    assert general_resolver.resolve(target="cow").resolver == "explicit"
    with pytest.raises(InvalidInputError, match="domain must be one of"):
        TargetResolver(domain="doom")  # type: ignore[arg-type]


# --- API: explicit target, errors, cache ----------------------------------------------------
def test_targets_explicit_target_wins(resolver: TargetResolver) -> None:
    got = resolver.resolve("find material and craft to obtain wool", target="  Zombie_Pigman ")
    assert got == Resolution("zombie pigman", True, "explicit")
    assert resolver.resolve(target="Cow") == Resolution("cow", True, "explicit")
    assert resolver.resolve("", target="cow").source == "explicit"  # instruction not inspected


@pytest.mark.parametrize("bad", ["", "   ", "\n\t"])
def test_targets_empty_explicit_target_is_invalid(resolver: TargetResolver, bad: str) -> None:
    with pytest.raises(InvalidInputError, match="target is empty"):
        resolver.resolve("hunt a cow", target=bad)


@pytest.mark.parametrize(
    ("instruction", "message"),
    [
        (None, "give an instruction"),
        ("", "empty or blank"),
        ("  \n ", "empty or blank"),
        ("x" * (MAX_INSTRUCTION_CHARS + 1), "more than 1000"),
        (42, "must be a string"),
    ],
)
def test_targets_invalid_instruction(resolver: TargetResolver, instruction, message: str) -> None:
    with pytest.raises(InvalidInputError, match=message) as info:
        resolver.resolve(instruction)
    assert info.value.code == "invalid_input"


def test_targets_cache_is_bounded_lru() -> None:
    resolver = TargetResolver(cache_size=2)
    first = resolver.resolve("hunt a cow")
    assert resolver.resolve("HUNT  a cow") is first  # key ignores case and spacing
    resolver.resolve("hunt a pig")
    resolver.resolve("hunt a cow")  # refresh: "hunt a pig" is now least recent
    resolver.resolve("hunt a sheep")
    assert resolver.cache_info() == {"size": 2, "max_size": 2}
    assert resolver.resolve("hunt a cow") is first
    resolver.cache_clear()
    assert resolver.cache_info()["size"] == 0
    assert TargetResolver(cache_size=0).resolve("hunt a cow") == first
    with pytest.raises(InvalidInputError):
        TargetResolver(cache_size=-1)


def test_targets_doctests() -> None:
    for module in (rules, general, targets_pkg):
        result = doctest.testmod(module)
        assert result.failed == 0 and result.attempted > 0, module.__name__


def test_targets_bench_script_writes_json(tmp_path: Path, capsys, cases: list[dict]) -> None:
    spec = importlib.util.spec_from_file_location("eval_targets", REPO / "bench/eval_targets.py")
    assert spec is not None and spec.loader is not None
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    out = tmp_path / "report.json"
    assert bench.main(["--json", str(out)]) == 0
    table = capsys.readouterr().out
    assert "overall" in table and "label:object-centric" in table and "category:combat" in table
    report = json.loads(out.read_text())
    expected = _rate([passes(c, *_pred(TargetResolver(), c["instruction"])) for c in cases])
    assert report["rates"]["overall"]["rate"] == pytest.approx(expected)
    assert report["rates"]["overall"]["total"] == len(cases)


# --- LLM path against a real local server ---------------------------------------------------
@dataclass
class FakeLLMServer:
    """State of the local OpenAI-compatible server: what to answer and what it received."""

    base_url: str = ""
    mode: str = "ok"  # ok | http500 | timeout
    content: str = '{"target": "cow", "object_centric": true}'
    requests: list[dict] = field(default_factory=list)
    release: threading.Event = field(default_factory=threading.Event)


@pytest.fixture
def llm_server(monkeypatch: pytest.MonkeyPatch) -> Iterator[FakeLLMServer]:
    for var in ("HTTP_PROXY", "HTTPS_PROXY", "ALL_PROXY", "http_proxy", "https_proxy", "all_proxy"):
        monkeypatch.delenv(var, raising=False)  # 127.0.0.1 must not go through a proxy
    state = FakeLLMServer()

    class Handler(BaseHTTPRequestHandler):
        def do_POST(self) -> None:
            body = json.loads(self.rfile.read(int(self.headers.get("Content-Length", 0))))
            auth = self.headers.get("Authorization")
            state.requests.append({"path": self.path, "auth": auth, "body": body})
            if self.path != "/v1/chat/completions":
                return self._reply(404, {"error": "not found"})
            if auth != f"Bearer {API_KEY}":
                return self._reply(401, {"error": "bad key"})
            if state.mode == "http500":
                return self._reply(500, {"error": "boom"})
            if state.mode == "timeout":
                state.release.wait(5)
            message = {"role": "assistant", "content": state.content}
            choice = {"index": 0, "message": message, "finish_reason": "stop"}
            self._reply(200, {"id": "c1", "object": "chat.completion", "choices": [choice]})

        def _reply(self, status: int, payload: dict) -> None:
            data = json.dumps(payload).encode()
            try:
                self.send_response(status)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)
            except OSError:  # the client gave up (timeout test)
                pass

        def log_message(self, *args: object) -> None:
            pass

    server = QuietHTTPServer(("127.0.0.1", 0), Handler)
    server.daemon_threads = True
    thread = threading.Thread(target=server.serve_forever, args=(0.02,), daemon=True)
    thread.start()
    state.base_url = f"http://127.0.0.1:{server.server_port}/v1"
    yield state
    state.release.set()
    server.shutdown()
    server.server_close()
    thread.join(2)


def _llm(server: FakeLLMServer, key: str | None = API_KEY, timeout_s: float = 2.0) -> LLMResolver:
    return LLMResolver(server.base_url, "test-model", key, timeout_s=timeout_s)


def test_targets_llm_prompt_speaks_of_minecraft_only_for_mineclip(
    llm_server: FakeLLMServer,
) -> None:
    """Other backends resolve with a domain-neutral system prompt (and the general rules when
    the LLM fails); a resolver cannot pair an LLM of one domain with the rules of another."""
    llm_server.content = '{"target": "red box", "object_centric": true}'
    prompts = {}
    for domain in ("minecraft", "general"):
        client = LLMResolver(llm_server.base_url, "m", API_KEY, timeout_s=2.0, domain=domain)
        resolver = TargetResolver(llm=client, domain=domain)
        assert resolver.resolve("go to the red box").resolver == "llm"
        prompts[domain] = llm_server.requests[-1]["body"]["messages"][0]["content"]
    assert "Minecraft" in prompts["minecraft"]
    assert not re.search(r"minecraft|minedojo|creeper|zombie|cow", prompts["general"], re.I)
    assert '"object_centric"' in prompts["general"] and '"red box"' in prompts["general"]
    with pytest.raises(InvalidInputError, match="domain is minecraft, not general"):
        TargetResolver(llm=_llm(llm_server), domain="general")
    with pytest.raises(ValueError, match="domain must be one of"):
        LLMResolver(llm_server.base_url, "m", None, domain="doom")


def test_targets_llm_answer_used_with_bearer_key(llm_server: FakeLLMServer) -> None:
    client = _llm(llm_server)
    resolver = TargetResolver(llm=client)
    try:
        assert resolver.resolve("milk the large animal") == Resolution("cow", True, "llm")
        assert resolver.resolve("milk the large animal").source == "llm"  # cached
    finally:
        client.close()
    assert len(llm_server.requests) == 1
    req = llm_server.requests[0]
    assert req["path"] == "/v1/chat/completions" and req["auth"] == f"Bearer {API_KEY}"
    assert req["body"]["model"] == "test-model"
    system, user = req["body"]["messages"]
    assert system["role"] == "system" and '"object_centric"' in system["content"]
    assert user == {"role": "user", "content": "milk the large animal"}
    assert API_KEY not in repr(client)


@pytest.mark.parametrize(
    ("content", "expected"),
    [
        ('```json\n{"target": "Zombie_Pigman", "object_centric": true}\n```', "zombie pigman"),
        ('Sure! The answer is {"target": "the iron ore", "object_centric": true}.', "iron ore"),
        ('{"target": null, "object_centric": false}', None),
    ],
)
def test_targets_llm_answer_parsing(llm_server: FakeLLMServer, content: str, expected) -> None:
    llm_server.content = content
    client = _llm(llm_server)
    try:
        res = TargetResolver(llm=client).resolve("some free-form task")
    finally:
        client.close()
    assert res == Resolution(expected, expected is not None, "llm")


@pytest.mark.parametrize(
    ("mode", "content", "log"),
    [
        ("http500", "", "HTTP 500"),
        ("ok", "I think it is a cow, probably.", "no usable JSON"),
        ("ok", '{"target": "", "object_centric": true}', "no usable JSON"),
        ("ok", '{"target": "cow", "object_centric": "yes"}', "no usable JSON"),
        ("timeout", "", "timed out"),
    ],
)
def test_targets_llm_failures_fall_back_to_rules(
    llm_server: FakeLLMServer, caplog: pytest.LogCaptureFixture, mode: str, content: str, log: str
) -> None:
    llm_server.mode, llm_server.content = mode, content
    client = _llm(llm_server, timeout_s=0.3)
    resolver = TargetResolver(llm=client)
    try:
        with caplog.at_level(logging.WARNING, logger=llm.__name__):
            got = resolver.resolve("obtain 8 beef in forest")
        assert got == Resolution("cow", True, "rules")
        assert log in caplog.text and API_KEY not in caplog.text
        assert resolver.cache_info()["size"] == 0  # a failure is retried next time
    finally:
        llm_server.release.set()
        client.close()


def test_targets_llm_wrong_key_and_transport(
    llm_server: FakeLLMServer, caplog: pytest.LogCaptureFixture
) -> None:
    transport = httpx.AsyncHTTPTransport(retries=0)
    client = LLMResolver(llm_server.base_url, "m", "wrong-key", transport=transport)
    try:
        with caplog.at_level(logging.WARNING, logger=llm.__name__):
            assert client.resolve("hunt a cow") is None
    finally:
        client.close()
    assert "HTTP 401" in caplog.text and "wrong-key" not in caplog.text
    unreachable = LLMResolver("http://127.0.0.1:9/v1", "m", None, timeout_s=0.5)
    try:
        assert TargetResolver(llm=unreachable).resolve("hunt a pig").target == "pig"
    finally:
        unreachable.close()


def test_targets_parse_answer_rejects_inconsistent_json() -> None:
    assert parse_answer('{"object_centric": true}') is None
    assert parse_answer('{"target": 3, "object_centric": true}') is None
    assert parse_answer("[1, 2]") is None
    got = parse_answer('noise {"a": 1} then {"target": "Sheep", "object_centric": true}')
    assert got is not None and got.target == "sheep"
