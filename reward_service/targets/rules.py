"""Rule-based instruction → target resolution (no network, deterministic, microseconds).

The pipeline is deliberately shallow because instructions are short imperative prompts:

1. Tokenise (case, ``_``/``-``, apostrophes and punctuation folded) and lemmatise plurals
   against the known vocabulary, so "Zombie_Pigmen" and "zombie pigman" read the same.
2. Whole-prompt templates that are never object-centric (MineDojo "find material and craft ...",
   "starting from ... tools, craft ...").
3. One left-to-right scan that tracks the governing verb and whether the clause is negated
   ("don't attack the cow"), instrumental ("with a diamond sword") or subordinate ("after
   crafting a sword, ..."), recording every known phrase (longest match) in that context.
4. The target is the best mention under an object-centric verb (main clause first, then
   earliest); mentions governed by build/craft/cook-like verbs never count, which is what makes
   "Build a cow farm" not object-centric. Items resolve to their source ("beef" → cow).
5. Unknown nouns after strong verbs ("hunt a turtle") fall back to the noun itself, so targets
   missing from the tables still resolve to something a CLIP vocabulary can use.
"""

from __future__ import annotations

import itertools
import re
from dataclasses import dataclass, replace

from . import knowledge as kb
from . import lexicon as lx

_TEMPLATES_NOT_OC = (
    re.compile(r"\bfind (the )?materials? and (craft|smelt|cook|make|build)\b"),
    re.compile(r"^starting from\b.*\b(craft|smelt|make|build)\b"),
)
_BOUNDARY = frozenset(",;.!?:()")
_TOWARDS = frozenset(("to", "towards", "toward", "into", "inside"))
_LOCATIVES = frozenset(("in", "at", "near", "by", "around", "across", "through", "on", "inside"))
_DEFERRING_MOTION = frozenset(("go", "walk", "run", "head", "move"))  # "go hunt a cow"
_VOCAB = frozenset(w for phrase, _, _ in kb.PHRASES for w in phrase.split())
_KNOWN_VERBS = lx.OC_VERBS | lx.NEUTRAL_VERBS | lx.NON_OC_VERBS | lx.MOTION_VERBS
_MAX_PHRASE = max(len(p.split()) for p, _, _ in kb.PHRASES)


def lemma(word: str) -> str:
    """Singularise ``word`` towards the known vocabulary ("endermen" → "enderman").

    Vocabulary-driven so that "grass", "cactus" and "lapis" are left alone while "leaves",
    "wolves" and unknown plurals (for the fallback noun) lose their plural ending. Aliases go
    through the same function, so text and tables always meet in the same form.
    """
    if word in lx.IRREGULAR_NOUNS:
        return lx.IRREGULAR_NOUNS[word]
    if word.endswith("men") and word[:-3] + "man" in _VOCAB:
        return word[:-3] + "man"  # endermen, pigmen
    if not word.endswith("s"):
        return word
    candidates = []
    if word.endswith("ies"):
        candidates += [word[:-3] + "y", word[:-1]]
    if word.endswith("ves"):
        candidates += [word[:-3] + "f", word[:-3] + "fe"]
    if word.endswith(("ses", "xes", "zes", "ches", "shes", "oes")):
        candidates.append(word[:-2])  # boxes, bushes (but "ores" is not "or")
    candidates.append(word[:-1])
    for cand in candidates:
        if cand in _VOCAB:
            return cand
    if word in _VOCAB or len(word) <= 3 or word.endswith(("ss", "us", "is")):
        return word
    return word[:-1]


_LEXICON: dict[tuple[str, ...], tuple[str, kb.Kind]] = {
    tuple(lemma(w) for w in phrase.split()): (canonical, kind)
    for phrase, canonical, kind in kb.PHRASES
}


def tokenize(text: str) -> list[str]:
    """Lowercase word and punctuation tokens; ``_``/``-`` split words, apostrophes vanish."""
    text = text.lower().replace("\u2019", "'").replace("'", "")
    text = re.sub(r"[_\-]+", " ", text)
    return re.findall(r"[a-z0-9]+|[,;.!?:()]", text)


def _verb_base(word: str) -> str | None:
    """The base form of ``word`` if it is a verb the rules know (any inflection)."""
    if word in lx.IRREGULAR_VERBS:
        return lx.IRREGULAR_VERBS[word]
    if word in _KNOWN_VERBS:
        return word
    stems = []
    for suffix in ("ing", "ed", "es", "s", "d"):
        if word.endswith(suffix) and len(word) - len(suffix) >= 2:
            stem = word[: -len(suffix)]
            stems += [stem, stem + "e"]
            if len(stem) > 2 and stem[-1] == stem[-2]:
                stems.append(stem[:-1])  # chopping → chop
            if stem.endswith("i"):
                stems.append(stem[:-1] + "y")  # flies → fly
    return next((s for s in stems if s in _KNOWN_VERBS), None)


@dataclass
class _Clause:
    """What governs the words being scanned: verb class and clause-level modifiers."""

    verb: str | None = None  # "oc" | "neutral" | "non" | None (no verb yet)
    negated: bool = False
    instrument: bool = False
    subordinate: bool = False
    opening: bool = True  # nothing but determiners/adverbs since the last boundary


@dataclass
class _Mention:
    start: int
    end: int
    canonical: str
    kind: kb.Kind
    ctx: _Clause


def _match_phrase(lemmas: list[str], i: int) -> tuple[int, str, kb.Kind] | None:
    """Longest known phrase at ``i``; a phrase opened by "the" ("the end") yields to a longer
    phrase starting one word later ("the end portal" is the end portal)."""
    for n in range(min(_MAX_PHRASE, len(lemmas) - i), 0, -1):
        hit = _LEXICON.get(tuple(lemmas[i : i + n]))
        if hit is not None:
            if lemmas[i] in lx.DETERMINERS:
                later = _match_phrase(lemmas, i + 1)
                if later is not None and later[0] + 1 > n:
                    return None
            return n, hit[0], hit[1]
    return None


def _names_thing(lemmas: list[str], j: int) -> bool:
    """Whether the object starting at ``j`` (after particles and determiners) is a thing."""
    while j < len(lemmas) and (
        lemmas[j] in lx.PARTICLES or lemmas[j] in lx.FALLBACK_SKIP or lemmas[j].isdigit()
    ):
        j += 1
    hit = _match_phrase(lemmas, j) if j < len(lemmas) else None
    return hit is not None and hit[2] not in ("nontarget", "scenery")


def _verb_class(tokens: list[str], lemmas: list[str], i: int, base: str, cl: _Clause) -> str | None:
    """The class a verb gives its clause, or ``None`` to leave the current one in force."""
    nxt = tokens[i + 1] if i + 1 < len(tokens) else ""
    past = tokens[i] in lx.PAST_FORMS or (tokens[i].endswith("ed") and tokens[i] != base)
    if cl.verb is not None and past:
        return None  # "cook the beef you got from a cow": a past form only modifies a noun
    if base == "make" and "way" in tokens[i + 1 : i + 3]:
        return "oc"  # "make your way to the village"
    if base in lx.MOTION_VERBS:
        if nxt in _TOWARDS:
            return "oc"  # "travel to the village" is approaching it
        return None if base in _DEFERRING_MOTION else "non"  # "travel over 1000 blocks"
    if base in lx.OC_VERBS:
        # "craft ... to obtain X": obtaining what was crafted is still crafting.
        if tokens[i - 1 : i] == ["to"] and cl.verb == "non" and base in lx.ACQUIRE_VERBS:
            return "non"
        return "oc"
    if base in lx.NEUTRAL_VERBS:  # "dig up coal" is about coal, "dig a hole" is not
        return "neutral" if _names_thing(lemmas, i + 1) else "non"
    return "non"


def _scan(tokens: list[str]) -> tuple[list[_Mention], list[tuple[int, str, _Clause]]]:
    """Walk the tokens once, returning phrase mentions and verb sites with their context."""
    lemmas = [lemma(t) for t in tokens]
    mentions: list[_Mention] = []
    verbs: list[tuple[int, str, _Clause]] = []
    cl = _Clause()
    i = 0
    while i < len(tokens):
        tok, prev = tokens[i], tokens[i - 1] if i else ""
        negation = next((p for p in lx.NEGATION_PHRASES if tuple(tokens[i : i + len(p)]) == p), ())
        base = _verb_base(tok)
        if tok in _BOUNDARY or tok in lx.CONJUNCTIONS:
            cl.negated = cl.instrument = False
            cl.subordinate = cl.subordinate and tok not in _BOUNDARY
            cl.opening = True
        elif tok in lx.SUBORDINATORS and cl.opening:
            cl.subordinate = True
        elif tok in lx.NEGATIONS or negation:
            cl.negated = True
            i += max(len(negation), 1)
            continue
        elif tok in lx.INSTRUMENTS:
            cl.instrument = True
        elif (
            base is not None
            and prev not in lx.DETERMINERS
            and (base not in lx.AMBIGUOUS_VERBS or cl.opening or prev in lx.VERB_OPENERS)
        ):
            cls = _verb_class(tokens, lemmas, i, base, cl)
            cl.verb = cls if cls is not None else cl.verb
            cl.instrument = cl.opening = False
            verbs.append((i, base, replace(cl)))
        elif (hit := _match_phrase(lemmas, i)) is not None:
            n, canonical, kind = hit
            mentions.append(_Mention(i, i + n, canonical, kind, replace(cl)))
            cl.opening = False
            i += n
            continue
        elif tok not in lx.DETERMINERS and not tok.isdigit() and tok not in lx.VERB_OPENERS:
            cl.opening = False
        i += 1
    return mentions, verbs


def _link_sources(tokens: list[str], mentions: list[_Mention]) -> None:
    """An item named with its source takes that source: "leather from a horse", "milk by
    milking the mooshroom", "string from cobwebs" (the explicit source beats the usual one)."""
    for a, b in itertools.pairwise(mentions):
        between = tokens[a.end : b.start]
        if (
            a.kind == "item"
            and b.kind == "entity"
            and between[:1] in (["from"], ["by"], ["off"])
            and len(between) <= 4
            and all(t in lx.DETERMINERS or _verb_base(t) for t in between[1:])
        ):
            a.canonical = b.canonical


def _acquiring(tokens: list[str], m: _Mention) -> bool:
    """Whether the nearest verb before ``m`` is an acquisition verb ("obtain a bed")."""
    for j in range(m.start - 1, -1, -1):
        base = _verb_base(tokens[j])
        if base is not None:
            return base in lx.ACQUIRE_VERBS
    return False


def _after_locative(tokens: list[str], start: int) -> bool:
    j = start - 1
    while j >= 0 and tokens[j] in lx.DETERMINERS:
        j -= 1
    return j >= 0 and tokens[j] in _LOCATIVES


def _candidates(tokens: list[str], mentions: list[_Mention]) -> list[tuple[float, int, str]]:
    """(priority, -position, target) for every mention that may be the target."""
    out: list[tuple[float, int, str]] = []
    for k, m in enumerate(mentions):
        ctx = m.ctx
        if m.kind == "nontarget" or ctx.negated or ctx.instrument or ctx.verb == "non":
            continue
        if m.end < len(tokens) and lemma(tokens[m.end]) in kb.CONSTRUCT_NOUNS:
            continue  # "cow farm", "creeper statue"
        if k + 1 < len(mentions) and mentions[k + 1].start == m.end:
            continue  # noun-noun compound: the head is the later noun ("water sheep")
        if m.kind == "scenery" and _after_locative(tokens, m.start):
            continue  # "hunt in the forest": a place to act in, not a thing to look at
        if m.kind == "artifact" and ctx.verb == "oc" and _acquiring(tokens, m):
            continue  # "obtain a bed" means crafting one
        prio = {"oc": 3.0, "neutral": 2.0, None: 1.0}[ctx.verb]
        prio -= 0.5 * ctx.subordinate + 2.5 * (m.kind == "scenery")
        out.append((prio, -m.start, m.canonical))
    return out


def _fallback_noun(tokens: list[str], verbs: list[tuple[int, str, _Clause]]) -> str | None:
    """The noun after a strong verb, for things the tables do not know ("hunt a turtle")."""
    for i, base, ctx in verbs:
        if base not in lx.FALLBACK_VERBS or ctx.negated or ctx.verb != "oc":
            continue
        j = i + 1
        while j < len(tokens) and (
            tokens[j] in lx.FALLBACK_SKIP or tokens[j] in lx.PARTICLES or tokens[j].isdigit()
        ):
            j += 1
        words: list[str] = []
        while j < len(tokens) and len(words) < 3:
            tok = tokens[j]
            stop = _BOUNDARY | lx.CONJUNCTIONS | lx.INSTRUMENTS | lx.PREPOSITIONS
            if tok in stop or _verb_base(tok) is not None:
                break
            words.append(tok)
            j += 1
        if words:
            words[-1] = lemma(words[-1])
            if words[-1] not in lx.STOP_NOUNS and words[-1] not in kb.CONSTRUCT_NOUNS:
                return " ".join(words)
    return None


def resolve_rules(instruction: str) -> tuple[str | None, bool]:
    """Resolve ``instruction`` to ``(target, object_centric)`` with the rules alone.

    Args:
        instruction: free text (a MineDojo prompt or a paraphrase); validated by the caller.

    Returns:
        ``(canonical target, True)``, or ``(None, False)`` when the instruction is not about
        approaching one visible object.

    >>> resolve_rules("obtain 8 log in jungle")
    ('tree', True)
    >>> resolve_rules("Build a cow farm.")
    (None, False)
    """
    tokens = tokenize(instruction)
    flat = " ".join(t for t in tokens if t not in _BOUNDARY)
    if any(p.search(flat) for p in _TEMPLATES_NOT_OC):
        return None, False
    mentions, verbs = _scan(tokens)
    _link_sources(tokens, mentions)
    candidates = _candidates(tokens, mentions)
    best = max(candidates, default=None)
    non_oc_verb = any(ctx.verb == "non" for _, _, ctx in verbs)
    if best is not None and (best[0] > 1.0 or not non_oc_verb):
        return best[2], True  # a verb-less mention never outweighs "build", "craft" ...
    noun = None if non_oc_verb and best is not None else _fallback_noun(tokens, verbs)
    return (noun, True) if noun else (None, False)
