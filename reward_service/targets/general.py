"""Domain-independent instruction → target rules, for backends that are not MineCLIP.

A general CLIP (OpenCLIP on ViZDoom, MiniWorld, Habitat ...) knows no game's items, so these
rules know no game either: only how English instructions are phrased. The Minecraft rules
(:mod:`.rules`) stay as they are for MineCLIP; nothing here reads their world knowledge.

1. Tokenise as the Minecraft rules do (case, ``_``/``-`` and punctuation folded).
2. Cut the text into clauses at punctuation, conjunctions and subordinators, and where "to",
   "by" or "without" open a verb phrase ("find the key *to unlock* the door", "defend the
   centre *by shooting* the monsters").
3. In each clause find the negation ("don't", "never", "avoid" ...) and the verb: the first
   known verb after openers ("please", "you must", "try to"), or an unknown first word followed
   by a determiner ("water the plant"; imperatives open with their verb). Verbs that name no
   object to approach (build, survive, explore, move, turn, jump, score ...) give no target;
   verbs of motion only do with "to"/"towards"/"through"/"into" ("go to the door", not "move
   forward three steps"); every other verb acts on its object (kill, pick up, open, touch).
4. The object is the noun phrase after the verb's particles, determiners and quantifiers, up to
   a preposition. Its head is singularised; abstract heads (inventory, score, health, steps)
   are no object. Modifiers that do not identify the object are dropped ("shiny", "nearest",
   "potted"); noun modifiers stay ("health pack", "coffee mug"). A colour stays only before a
   shape noun ("red box", "blue ball"): there the colour is what tells the objects apart,
   while a "red door" is a door.
5. The target is the object of the first non-negated main clause, else of the first
   subordinate one, else a verb-less noun phrase (when no verb said the task is not about an
   object). No object at all means the task is not object-centric.
"""

from __future__ import annotations

from dataclasses import dataclass

from . import lexicon as lx
from .rules import tokenize


def _words(text: str) -> frozenset[str]:
    return frozenset(text.split())


# Verbs whose clause is about doing something, not about reaching a visible object.
NON_OBJECT_VERBS = _words(
    "build construct make create craft dig place put survive explore wander roam move turn "
    "rotate jump hop wait stay count maximise maximize minimise minimize score keep stand sit "
    "crouch duck strafe do spin sleep save earn win finish complete play learn rest escape hide "
    "dodge live last remain stop idle reload cook bake write draw paint sing dance think"
)
MOTION_VERBS = _words(
    "go walk run move head navigate travel proceed return come drive fly swim climb hurry rush"
)
# Verbs that act on (or seek) their object; unknown imperatives are treated the same way.
ACTION_VERBS = _words(
    "hunt kill slay attack fight shoot hit punch strike kick smash destroy defeat eliminate blow "
    "burn stab chase catch tame pet feed milk shear capture obtain get collect gather harvest "
    "acquire grab pick take bring fetch carry loot steal mine chop cut break find locate search "
    "seek look spot discover visit approach reach enter face watch observe stare track centre "
    "center focus touch push pull press flip toggle open close unlock lock use activate hold "
    "lift eat consume water clean wash retrieve deliver defend protect guard knock ring"
)
_KNOWN_VERBS = NON_OBJECT_VERBS | MOTION_VERBS | ACTION_VERBS
_TOWARDS = _words("to towards toward into through onto inside")
_PARTICLES = _words("up down on off at for to towards toward into onto through over around out")
_NEGATORS = _words(
    "dont doesnt didnt shouldnt wont cant cannot mustnt not never no avoid avoiding ignore "
    "ignoring without except instead rather nor"
)
_OPENERS = _words(
    "please now first then next finally quickly just carefully also you we i must should need "
    "needs have has to try tries lets let us can could will would is are be am always"
)
_SUBORDINATORS = _words("after before once when whenever while until till if unless as")
_CONJUNCTIONS = _words("and then but or so plus nor")
_VERB_OPENING = _words("to by without")  # open a verb phrase: "to unlock", "by shooting"
_BOUNDARY = frozenset(",;.!?:()")
_DETERMINERS = _words(
    "a an the some any this that these those my your his her its our their every each all both "
    "either few several many much more most other another lots lot of bunch pair couple me us "
    "him them it yourself myself one two three four five six seven eight nine ten twice"
)
_PREPOSITIONS = _words(
    "in on at by near from into inside under over above below behind beside around through "
    "across along to for of with without using than like next toward towards until onto off "
    "while before after"
)
_ADVERBS = _words("instead again now first then too also here there once twice please")
_PHRASE_ENDS = _PREPOSITIONS | _NEGATORS | _ADVERBS
_NON_IDENTIFYING = _words(
    "big small large little tiny huge giant tall short long nearest closest nearby near far "
    "farthest furthest next first second third last other same new old shiny bright dark "
    "only single lone whole entire remaining hidden"
)
_ADJECTIVE_ENDINGS = ("y", "ive", "ous", "ful", "less", "ed", "est", "ish", "ic", "able", "ible")
COLOURS = _words(
    "red green blue yellow purple orange pink brown black white grey gray cyan magenta violet"
)
# Objects that are nothing but a shape: their colour identifies them (MiniWorld, BabyAI).
SHAPE_NOUNS = _words(
    "ball box cube block sphere cylinder cone pyramid key object shape square circle triangle "
    "star disc disk token"
)
# Heads that are no visible object: interface, quantities, directions, the task itself.
ABSTRACT_NOUNS = _words(
    "inventory menu score point health hp life live level stage game step time second minute "
    "turn way distance direction left right forward backward center centre middle nothing "
    "something anything everything goal task objective mission job aim it them yourself myself "
    "setting option screen camera view place spot area"
)
_IE_NOUNS = _words("zombie cookie movie pie tie hoodie rookie goalie brownie genie pixie")
_MAX_PHRASE = 3


@dataclass
class _Clause:
    tokens: list[str]
    subordinate: bool


def _verb(word: str) -> str | None:
    """The base form of ``word`` if it is a verb these rules know (any inflection)."""
    if word in lx.IRREGULAR_VERBS:
        return lx.IRREGULAR_VERBS[word]
    if word in _KNOWN_VERBS:
        return word
    for suffix in ("ing", "ed", "es", "s", "d"):
        stem = word[: -len(suffix)]
        if word.endswith(suffix) and len(stem) >= 2:
            for cand in (stem, stem + "e", stem[:-1] if stem[-1:] == stem[-2:-1] else ""):
                if cand in _KNOWN_VERBS:
                    return cand
    return None


def singular(word: str) -> str:
    """A plural head noun's singular ("gems" → "gem", "boxes" → "box"); others unchanged."""
    if word in lx.IRREGULAR_NOUNS:
        return lx.IRREGULAR_NOUNS[word]
    if len(word) <= 3 or not word.endswith("s") or word.endswith(("ss", "us", "is")):
        return word
    if word.endswith("ies") and len(word) > 4 and word[:-1] not in _IE_NOUNS:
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
        if tok in _BOUNDARY or tok in _CONJUNCTIONS:
            close()
            subordinate = False
        elif tok in _SUBORDINATORS and not current:
            subordinate = True
        elif tok in _VERB_OPENING and current and _opens_verb_phrase(nxt, after):
            close()
            subordinate = True
            current.append(tok)
        else:
            current.append(tok)
    close()
    return out


def _opens_verb_phrase(nxt: str, after: str) -> bool:
    """Whether the word after "to"/"by"/"without" is a verb: known, or followed by "the"."""
    if not nxt or nxt in _DETERMINERS:
        return False
    return _verb(nxt) is not None or nxt.endswith("ing") or after in _DETERMINERS


def _object(words: list[str]) -> str | None:
    """The object noun phrase at the start of ``words`` (after particles and determiners)."""
    j = 0
    while j < len(words) and (
        words[j] in _PARTICLES or words[j] in _DETERMINERS or words[j].isdigit()
    ):
        j += 1
    phrase: list[str] = []
    for word in words[j:]:
        if word in _PHRASE_ENDS or word.endswith("ly") or _verb(word) in NON_OBJECT_VERBS:
            break
        phrase.append(word)
    phrase = phrase[-_MAX_PHRASE:]
    if not phrase:
        return None
    head = singular(phrase[-1])
    if head in ABSTRACT_NOUNS or head.isdigit():
        return None
    modifiers = [w for w in phrase[:-1] if _identifies(w, head)]
    return " ".join([*modifiers, head])


def _identifies(modifier: str, head: str) -> bool:
    """Whether ``modifier`` belongs in the target name (see the module docstring, step 4)."""
    if modifier in COLOURS:
        return head in SHAPE_NOUNS
    return modifier not in _NON_IDENTIFYING and not modifier.endswith(_ADJECTIVE_ENDINGS)


@dataclass(frozen=True)
class _Reading:
    target: str | None
    negated: bool
    has_verb: bool
    non_object_verb: bool


def _read(clause: list[str]) -> _Reading:
    """The clause's negation, verb class and object."""
    negated = False
    i = 0
    while i < len(clause):
        tok = clause[i]
        if tok in _NEGATORS:
            negated = True
        elif tok in _VERB_OPENING and i == 0:
            pass
        elif tok == "do" and i + 1 < len(clause) and clause[i + 1] in _NEGATORS:
            pass  # "do not ..."
        elif (base := _verb(tok)) is not None:
            nxt = clause[i + 1] if i + 1 < len(clause) else ""
            if base in MOTION_VERBS and _verb(nxt) is not None:
                i += 1  # "go find the bed": the second verb governs
                continue
            if base in MOTION_VERBS and nxt not in _TOWARDS:
                return _Reading(None, negated, True, True)  # "move forward three steps"
            if base in NON_OBJECT_VERBS and base not in MOTION_VERBS:
                return _Reading(None, negated, True, True)
            return _Reading(_object(clause[i + 1 :]), negated, True, False)
        elif tok not in _OPENERS:
            nxt = clause[i + 1] if i + 1 < len(clause) else ""
            if nxt in _DETERMINERS or nxt in _PARTICLES:  # "water the plant"
                return _Reading(_object(clause[i + 1 :]), negated, True, False)
            return _Reading(_object(clause[i:]), negated, False, False)
        i += 1
    return _Reading(None, negated, False, False)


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
    readings = [(c, _read(c.tokens)) for c in _clauses(tokenize(instruction))]
    live = [(c, r) for c, r in readings if not r.negated and r.target is not None]
    for wanted in (
        lambda c, r: r.has_verb and not c.subordinate,
        lambda c, r: r.has_verb,
        lambda c, r: not any(x.non_object_verb for _, x in readings),
    ):
        found = next((r.target for c, r in live if wanted(c, r)), None)
        if found is not None:
            return found, True
    return None, False
