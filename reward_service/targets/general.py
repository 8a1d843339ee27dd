"""Domain-independent instruction → target rules, for backends that are not MineCLIP.

A general CLIP (OpenCLIP on ViZDoom, MiniWorld, Habitat ...) knows no game's items, so these
rules know no game either: only how English instructions are phrased, and which English words
can be nouns (:mod:`.pos`, a lexicon with parts of speech). The Minecraft rules (:mod:`.rules`)
stay as they are for MineCLIP; nothing here reads their world knowledge.

1. Tokenise as the Minecraft rules do (case, ``_``/``-`` and punctuation folded).
2. Cut the text into clauses at punctuation, conjunctions and subordinators, and where "to",
   "by" or "without" open a verb phrase ("find the key *to unlock* the door", "defend the
   centre *by shooting* the monsters").
3. In each clause find the negation ("don't", "never", "avoid" ...) and the verb: a subject
   before an auxiliary is skipped ("the robot should ..."), so are openers, fillers and adverbs
   ("please", "um", "maybe"); then the first known verb, or a first word the lexicon calls a
   verb, or any first word followed by a determiner ("water the plant").
   * Verbs that name no object to approach (build, survive, explore, type, describe ...) give
     no target.
   * Verbs of motion and of position name an object only through a preposition of place
     ("go over to the sofa", "head for the armor", "sit on the couch", "stop at the sign",
     "stand close to the door"; not "move forward three steps" or "stay in your lane").
   * "turn" does only as "turn on/off"; "put"/"place" name what they move only when a
     destination follows ("put the ball next to the box", not "place a block").
   * Every other verb acts on its object (kill, pick up, open, touch, follow).
4. The object is the noun phrase after the verb's particles, determiners, quantifiers and
   "close to"/"next to"/"in front of", up to a preposition, pronoun or a word the lexicon says
   is no noun or adjective ("the zombie *you see*", "the car *ahead*"). Its head must be able to
   be a noun (or be unknown to the lexicon, as game objects are); a head that is also an
   adverb ("close", "fast", "up") or a bare adjective is no object, and neither are abstract
   heads (inventory, score, steps) and the scene itself (room, maze, floor). The head is
   singularised; "the green one" takes its head from another clause. Modifiers that do not
   identify the object are dropped ("shiny", "nearest"); noun modifiers stay ("health pack").
   A colour stays only before a shape noun ("red box", "blue ball"): there the colour is what
   tells the objects apart, while a "red door" is a door.
5. The target is the object of the first non-negated main clause, else of the first
   subordinate one, else a verb-less noun phrase (when no verb said the task is not about an
   object). No object at all means the task is not object-centric.
"""

from __future__ import annotations

from dataclasses import dataclass

from . import general_words as gw
from . import lexicon as lx
from . import pos
from .rules import tokenize


@dataclass
class _Clause:
    tokens: list[str]
    subordinate: bool


def _verb(word: str) -> str | None:
    """The base form of ``word`` if it is a verb these rules know (any inflection)."""
    if word in lx.IRREGULAR_VERBS:
        return lx.IRREGULAR_VERBS[word]
    if word in gw.KNOWN_VERBS:
        return word
    for suffix in ("ing", "ed", "es", "s", "d"):
        stem = word[: -len(suffix)]
        if word.endswith(suffix) and len(stem) >= 2:
            for cand in (stem, stem + "e", stem[:-1] if stem[-1:] == stem[-2:-1] else ""):
                if cand in gw.KNOWN_VERBS:
                    return cand
    return None


def singular(word: str) -> str:
    """A plural head noun's singular ("gems" → "gem", "knives" → "knife"); others unchanged."""
    if word in lx.IRREGULAR_NOUNS:
        return lx.IRREGULAR_NOUNS[word]
    if len(word) <= 3 or not word.endswith("s") or word.endswith(("ss", "us", "is")):
        return word
    known = pos.noun_lemma(word)
    if known is not None:
        return known
    if word.endswith("ies") and len(word) > 4 and word[:-1] not in gw.IE_NOUNS:
        return word[:-3] + "y"
    if word.endswith(("ches", "shes", "xes", "zes", "sses")):
        return word[:-2]
    return word[:-1]


def _clauses(tokens: list[str]) -> list[_Clause]:
    """Cut ``tokens`` where a new clause or verb phrase starts (see the module docstring)."""
    out: list[_Clause] = []
    current: list[str] = []
    subordinate = False

    def close() -> None:
        if current:
            out.append(_Clause(list(current), subordinate))
        current.clear()

    for i, tok in enumerate(tokens):
        nxt = tokens[i + 1] if i + 1 < len(tokens) else ""
        after = tokens[i + 2] if i + 2 < len(tokens) else ""
        if tok in gw.BOUNDARY or tok in gw.CONJUNCTIONS:
            close()
            subordinate = False
        elif tok in gw.SUBORDINATORS and not current:
            subordinate = True
        elif tok in gw.CLAUSE_SUBORDINATORS:  # "walk until you see the pillar"
            close()
            subordinate = True
        elif tok in gw.VERB_OPENING and current and _opens_verb_phrase(nxt, after):
            close()
            subordinate = True
            current.append(tok)
        else:
            current.append(tok)
    close()
    return out


def _opens_verb_phrase(nxt: str, after: str) -> bool:
    """Whether the word after "to"/"by"/"without" is a verb: known, or followed by "the"."""
    if not nxt or nxt in gw.DETERMINERS:
        return False
    return _verb(nxt) is not None or nxt.endswith("ing") or after in gw.DETERMINERS


def _skip_to_object(words: list[str]) -> int:
    """Index of the first word after particles, determiners and "close to"-like openers."""
    j = 0
    while j < len(words):
        word = words[j]
        if word in gw.PARTICLES or word in gw.DETERMINERS or word.isdigit():
            j += 1
        elif word in gw.APPROACH and any(w in gw.PARTICLES for w in words[j + 1 : j + 4]):
            j += 1  # "close to", "right next to", "all the way to"
        elif word in gw.NEAR and j + 1 < len(words) and words[j + 1] in gw.DETERMINERS:
            j += 1  # "pull over near the hydrant"
        elif words[j : j + 3] == ["in", "front", "of"]:
            j += 3
        elif word == "as" and j + 1 < len(words) and words[j + 1] in ("many", "much", "few"):
            j += 2  # "kill as many monsters as you can"
        else:
            break
    return j


def _noun_phrase(words: list[str], determined: bool) -> list[str]:
    """The words of the noun phrase opening ``words``, trailing non-nouns trimmed."""
    phrase: list[str] = []
    end = ""
    for k, word in enumerate(words):
        nxt = words[k + 1] if k + 1 < len(words) else ""
        if (
            word in gw.PHRASE_ENDS
            or word.endswith("ly")
            or word in gw.DETERMINERS - gw.PLURAL_HEADS
            or (word == "next" and nxt == "to")  # "the chair next to ...", but "the next exit"
        ):
            end = word
            break
        base = _verb(word)
        doing = base in gw.NON_OBJECT_VERBS or (base in gw.POSITION_VERBS and base == word)
        if doing and not ((phrase or determined) and pos.can_be_noun(word)):
            break  # "press jump twice", but "a high score", "the switch", "parking garage"
        tags = pos.parts_of_speech(word)
        if word in gw.AUX_NOUNS and phrase and (not nxt or nxt in gw.PHRASE_ENDS):
            pass  # "the trash can": a noun after a noun, where no verb can follow
        elif pos.is_auxiliary(word) or (tags and not tags & {pos.NOUN, pos.ADJ}):
            participle = pos.can_be_verb(word) and nxt not in gw.PHRASE_ENDS  # "hidden chest"
            if not (participle and nxt and pos.can_be_noun(nxt)):
                break
        phrase.append(word)
    if end == "of" and len(phrase) > 1 and pos.ADJ in pos.parts_of_speech(phrase[-1]):
        phrase.pop()  # "a backpack full of ammo"
    while phrase and not pos.can_be_noun(phrase[-1]):
        phrase.pop()  # "the chair closest", "the car ahead"
    return phrase[-gw.MAX_PHRASE :]


def _object(words: list[str]) -> str | None:
    """The object noun phrase at the start of ``words``, or ``None`` if it names none."""
    j = _skip_to_object(words)
    determined = j > 0 and words[j - 1] in gw.DETERMINERS
    phrase = _noun_phrase(words[j:], determined)
    if not phrase:
        return None
    head = singular(phrase[-1])
    after = j + len(phrase)
    if head in gw.ABSTRACT_NOUNS and words[after : after + 1] == ["of"]:
        return _object(words[after + 1 :])  # "the edge of the bed": the bed
    if head in gw.ABSTRACT_NOUNS or head.isdigit():
        return None
    if not _is_object_head(head, phrase, determined):
        return None
    modifiers = [w for w in phrase[:-1] if _identifies(w, head)]
    return " ".join([*modifiers, head])


def _is_object_head(head: str, phrase: list[str], determined: bool) -> bool:
    """Whether ``head`` reads as a noun here. Alone, without a determiner, it must be nothing
    but a noun (or verb): "close", "fast", "up" are adverbs there. A determiner or a modifier
    says it is a noun phrase ("the square", "traffic light")."""
    if head in gw.PLURAL_HEADS:
        return len(phrase) > 1
    if len(phrase) > 1 or determined:
        return True
    return not pos.parts_of_speech(head) & {pos.ADV, pos.ADJ}


def _identifies(modifier: str, head: str) -> bool:
    """Whether ``modifier`` belongs in the target name (see the module docstring, step 4)."""
    if modifier in gw.COLOURS:
        return head in gw.SHAPE_NOUNS or head in gw.PLURAL_HEADS
    tags = pos.parts_of_speech(modifier)
    if tags and not tags & {pos.NOUN, pos.ADJ}:
        return False  # a participle describes ("falling fruit"), the noun names
    if pos.NOUN in tags and pos.ADJ not in tags:
        return True  # a noun modifier: "traffic light", "coffee mug"
    return modifier not in gw.NON_IDENTIFYING and not modifier.endswith(gw.ADJECTIVE_ENDINGS)


@dataclass(frozen=True)
class _Reading:
    target: str | None
    negated: bool
    has_verb: bool
    non_object_verb: bool
    place: bool = False  # reached "into"/"through": a place entered, the object may be inside


def _after_subject(clause: list[str]) -> int:
    """Where the predicate starts: after "the robot should", "the agent must" (else 0)."""
    for k, tok in enumerate(clause[:5]):
        if tok in gw.NEGATORS or _verb(tok) is not None:
            return 0
        if k > 0 and pos.is_auxiliary(tok) and tok not in gw.DETERMINERS:
            return k + 1
    return 0


def _through_place(words: list[str], preps: frozenset[str]) -> tuple[str | None, str]:
    """The object of a place preposition after a motion or position verb ("over to the X")."""
    j = 0
    while j < len(words) and words[j] not in preps:
        adverb = pos.ADV in pos.parts_of_speech(words[j])  # "head straight for the sign"
        if not (words[j] in gw.APPROACH or words[j] in gw.PARTICLES or adverb):
            break
        j += 1
    if j >= len(words) or words[j] not in preps:
        return None, ""
    if words[j] == "for" and (j + 1 >= len(words) or words[j + 1] not in ("the", "a", "an")):
        return None, ""  # "for two blocks" is how long, "head for the door" is where
    return _object(words[j + 1 :]), words[j]


def _placed(words: list[str]) -> str | None:
    """What "put"/"place" moves, when a destination follows ("put the ball in the box")."""
    if not any(w in gw.PREPOSITIONS or w in gw.APPROACH for w in words[1:]):
        return None
    return _object(words)


def _read(clause: list[str]) -> _Reading:
    """The clause's negation, verb class and object."""
    negated = False
    i = _after_subject(clause)
    opening = True
    while i < len(clause):
        tok = clause[i]
        nxt = clause[i + 1] if i + 1 < len(clause) else ""
        rest = clause[i + 1 :]
        if tok in gw.NEGATORS:
            negated = True
        elif tok in gw.VERB_OPENING and opening:
            pass
        elif tok == "do" and nxt in gw.NEGATORS:
            pass  # "do not ..."
        elif (base := _verb(tok)) is not None or (opening and _lexicon_verb(tok, nxt)):
            base = base or tok
            if base == "leave" and "alone" in rest:
                negated = True  # "leave the barrels alone"
            if (base, nxt) in gw.IDIOMS:
                base, rest = gw.IDIOMS[base, nxt], rest[1:]
            if rest[1:2] == ["way"] and rest[0] in gw.DETERMINERS:
                base = "go"  # "make your way to the key", "find your way to the exit"
                rest = rest[2:]
            if base in gw.MOTION_VERBS and (_verb(nxt) is not None or _lexicon_verb(nxt, "")):
                i += 1  # "go find the bed", "go sit on the couch": the second verb governs
                opening = True
                continue
            if base in gw.MOTION_VERBS or base in gw.POSITION_VERBS:
                preps = gw.TOWARDS if base in gw.MOTION_VERBS else gw.AT
                found, prep = _through_place(rest, preps)
                return _Reading(found, negated, True, found is None, prep in gw.INTO)
            if base in ("turn", "switch") and nxt in ("on", "off"):
                return _Reading(_object(rest[1:]), negated, True, False)
            if base in gw.AIMING_VERBS and gw.AIMED_THROUGH[base] in rest:
                where = rest[rest.index(gw.AIMED_THROUGH[base]) + 1 :]
                return _Reading(_object(where), negated, True, False)
            if base in gw.PLACING_VERBS:
                found = _placed(rest)
                return _Reading(found, negated, True, found is None)
            if base in gw.NON_OBJECT_VERBS:
                return _Reading(None, negated, True, True)
            return _Reading(_object(rest), negated, True, False)
        elif tok not in gw.OPENERS and not pos.is_adverb_only(tok) and not pos.is_auxiliary(tok):
            if nxt in gw.DETERMINERS or nxt in gw.PARTICLES:  # "water the plant"
                return _Reading(_object(rest), negated, True, False)
            return _Reading(_object(clause[i:]), negated, False, False)
        else:
            opening = True
        i += 1
    return _Reading(None, negated, False, False)


def _lexicon_verb(word: str, nxt: str) -> bool:
    """An imperative the rules do not list but the lexicon knows as a verb ("park next to")."""
    closed = (
        gw.DETERMINERS | gw.PRONOUNS | gw.PREPOSITIONS | gw.PARTICLES | gw.APPROACH | gw.OPENERS
    )
    if not word or word in closed or not pos.can_be_verb(word):
        return False
    if not nxt or nxt in gw.DETERMINERS or nxt in gw.PREPOSITIONS or nxt in gw.APPROACH:
        return True
    return not pos.can_be_noun(nxt) and pos.ADV in pos.parts_of_speech(nxt)  # "brake hard"


def _with_head(target: str, readings: list[_Reading]) -> str | None:
    """ "the green one" → "green ball", the head of another clause's object."""
    *modifiers, head = target.split()
    if head not in gw.PLURAL_HEADS:
        return target
    other = next((r.target for r in readings if r.target and r.target.split()[-1] != head), None)
    if other is None:
        return None
    noun = other.split()[-1]
    return " ".join([*(m for m in modifiers if _identifies(m, noun)), noun])


def resolve_general(instruction: str) -> tuple[str | None, bool]:
    """Resolve ``instruction`` to ``(target, object_centric)`` without any game's lexicon.

    Args:
        instruction: free text from any first-person environment; validated by the caller.

    Returns:
        ``(target, True)``, or ``(None, False)`` when no clause is about an object to approach.

    >>> resolve_general("pick up the blue ball")
    ('blue ball', True)
    >>> resolve_general("don't touch the lava, open the red door")
    ('door', True)
    >>> resolve_general("survive as long as you can")
    (None, False)
    """
    clauses = _clauses(tokenize(instruction))
    readings = [(c, _read(c.tokens)) for c in clauses]
    everything = [r for _, r in readings]
    live = [(c, r) for c, r in readings if not r.negated and r.target is not None]
    for wanted in (
        lambda c, r: r.has_verb and not c.subordinate and not r.place,
        lambda c, r: r.has_verb and not c.subordinate,
        lambda c, r: r.has_verb,
        lambda c, r: not any(x.non_object_verb for x in everything),
    ):
        for c, r in live:
            found = _with_head(r.target, everything) if r.target and wanted(c, r) else None
            if found is not None:
                return found, True
    return None, False
