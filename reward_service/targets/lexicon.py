"""English function words and verb classes for the rule-based target resolver.

Separate from :mod:`reward_service.targets.knowledge` (what exists in Minecraft) because these
lists describe how instructions are *phrased*: which verbs make a clause about approaching an
object ("hunt", "obtain", "find"), which never do ("build", "craft", "cook"), and which words
negate ("don't", "instead of"), subordinate ("after ...") or introduce a tool ("with ...").
"""

from __future__ import annotations


def _words(text: str) -> frozenset[str]:
    """A set of whitespace-separated words (keeps the long word lists readable)."""
    return frozenset(text.split())


# --- verbs -------------------------------------------------------------------------------------
# "oc": the object of the verb is something to walk up to and look at (hunt, obtain, find ...).
OC_VERBS = _words(
    "hunt kill slay attack fight combat shoot hit punch strike defeat murder battle chase catch "
    "tame milk shear hook pet lure capture obtain get collect gather harvest acquire grab pick "
    "bring fetch loot mine chop cut break quarry find locate search seek look spot discover "
    "explore visit approach reach enter face watch observe stare track centre center focus"
)
# "neutral": object-centric only when their object is a known thing ("dig up coal" vs "dig a hole").
NEUTRAL_VERBS = _words("dig breed feed destroy interact smash")
# Not about approaching one visible object even when an object is named ("build a cow farm").
NON_OC_VERBS = _words(
    "build construct make create craft smelt cook bake brew roast fry grill place put set plant "
    "sow grow survive travel fill launch light decorate design draw paint write sculpt carve "
    "enchant repair trade ride sail race fly swim jump climb sleep clog lead open close "
    "hide turn furnish equip wear eat drink throw drop store sort organize organise play spawn "
    "summon teleport install wire power activate convert transform dye colour color flood drain "
    "clear flatten terraform renovate upgrade expand defend protect guard escape wait stay "
    "practice practise undertake implement incorporate generate produce assemble replicate "
    "recreate erect setup prepare pave irrigate forge smith imagine read learn stack tunnel "
    "cultivate raise dance sit sprint sneak fish trap"
)
# Verbs of motion become "approach" when followed by to/towards/into ("travel to the village").
MOTION_VERBS = _words("go walk run head move travel swim fly sail ride navigate")
# Acquisition verbs: after "craft ... to" they still mean crafting; before a bed, crafting it.
ACQUIRE_VERBS = _words("obtain get collect gather harvest acquire grab fetch loot")
# Verbs that may stand before an unknown noun and still name a target ("hunt a turtle").
FALLBACK_VERBS = _words(
    "hunt kill slay attack fight combat shoot tame shear hook find locate search seek spot "
    "discover approach visit mine chop harvest break punch"
)
IRREGULAR_VERBS = {
    "found": "find", "got": "get", "gotten": "get", "dug": "dig", "shot": "shoot",
    "fought": "fight", "slew": "slay", "slain": "slay", "caught": "catch", "sought": "seek",
    "built": "build", "made": "make", "grew": "grow", "grown": "grow", "rode": "ride",
    "ridden": "ride", "swam": "swim", "flew": "fly", "flown": "fly", "ate": "eat", "eaten": "eat",
    "drank": "drink", "threw": "throw", "thrown": "throw", "brought": "bring", "led": "lead",
    "slept": "sleep", "drew": "draw", "drawn": "draw", "wrote": "write", "written": "write",
    "broke": "break", "broken": "break", "struck": "strike", "went": "go", "gone": "go",
    "goes": "go", "hid": "hide", "hidden": "hide", "lit": "light", "fed": "feed", "bred": "breed",
    "ran": "run", "wore": "wear", "worn": "wear", "sat": "sit",
}  # fmt: skip
PAST_FORMS = frozenset(IRREGULAR_VERBS) - {"goes"}
# Words that are both a verb and a thing ("milk the cow" / "obtain milk"): a verb only when they
# open a clause (after "go", "to", "and", "please"...).
AMBIGUOUS_VERBS = _words(
    "milk shear mine hook light face set drop lead fly head place plant trap fish cut pick watch "
    "spot tunnel dye paint race sail ride stay pet hit track center centre power store wire"
)
IRREGULAR_NOUNS = {
    "wolves": "wolf", "cacti": "cactus", "potatoes": "potato", "tomatoes": "tomato",
    "mice": "mouse", "geese": "goose", "knives": "knife", "shelves": "shelf", "loaves": "loaf",
    "calves": "calf", "children": "child", "fungi": "fungus", "oxen": "ox",
}  # fmt: skip
# --- function words ----------------------------------------------------------------------------
NEGATIONS = _words(
    "dont doesnt didnt shouldnt wont cant cannot mustnt not never no nor neither ignore ignoring "
    "avoid avoiding skip spare"
)
NEGATION_PHRASES = (
    ("instead", "of"), ("rather", "than"), ("other", "than"), ("except",), ("away", "from"),
    ("besides",), ("without",), ("but", "not"),
)  # fmt: skip
SUBORDINATORS = _words("after before once when whenever while until till if unless")
INSTRUMENTS = _words("with using wearing holding given equipped wielding via")
CONJUNCTIONS = _words("and but then so or also plus")
DETERMINERS = _words(
    "a an the some any this that these those my your his her its our their every each all few "
    "several many much more lots lot of one two three"
)
VERB_OPENERS = _words(
    "to go and then or but so please lets let us you we i can could should must will would try "
    "trying keep now first also just quickly dont not never do next finally instead carefully "
    "doesnt shouldnt wont cant cannot mustnt"
)
FALLBACK_SKIP = DETERMINERS | _words(
    "nearest closest nearby near wild big small little baby giant huge tiny hidden secret rare "
    "new old up down for out around other single lone random tall large"
)
PARTICLES = _words("up down out for through into")
PREPOSITIONS = _words(
    "in on at by near from into inside under over above below behind beside around through "
    "across along to for of within without until while than like"
)
STOP_NOUNS = _words(
    "world way time place spot thing something anything everything it them material resource "
    "item stuff food area location path hole minecraft game one someone somewhere help shelter "
    "night day end top bottom side edge middle map upperbound sky ground floor distance block "
    "mob animal monster creature enemy target object here there"
)
