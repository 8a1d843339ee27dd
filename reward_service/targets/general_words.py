"""Word classes of English instructions for the general target rules (:mod:`.general`).

Closed classes (determiners, pronouns, prepositions, particles) and the verb classes that say
whether a clause is about reaching an object. Which open-class words can be nouns comes from the
lexicon (:mod:`.pos`), not from here; these lists are how instructions are *phrased*.
"""

from __future__ import annotations


def words(text: str) -> frozenset[str]:
    """A set of whitespace-separated words (keeps the long lists readable)."""
    return frozenset(text.split())


# Verbs whose clause is about doing something, not about reaching a visible object.
NON_OBJECT_VERBS = words(
    "build construct make create craft dig survive explore wander roam move turn rotate "
    "count maximise maximize minimise minimize score keep crouch duck strafe do spin sleep "
    "save earn win finish complete play learn rest escape dodge live last idle reload cook bake "
    "write draw paint sing dance think type say tell speak talk describe explain answer ask "
    "report shout greet memorize memorise remember imagine plan listen read change switch swap"
)
# Verbs of motion and of position: an object only through a preposition of place.
MOTION_VERBS = words(
    "go walk run move head navigate travel proceed return come drive fly swim climb hurry rush"
)
POSITION_VERBS = words("stand sit stop park wait stay remain hide lie kneel jump hop land step")
PLACING_VERBS = words("put place set drop throw")  # act on what they move, given a destination
# "aim your pistol at the baron", "use the rifle on the spider": the object is where, not what
AIMED_THROUGH = {"aim": "at", "point": "at", "use": "on"}
AIMING_VERBS = frozenset(AIMED_THROUGH)
# Verb + noun idioms that are one verb: "open fire on the imp", "take cover behind the crate".
IDIOMS = {("open", "fire"): "shoot", ("take", "cover"): "hide"}
# Verbs that act on (or seek) their object; unknown imperatives are treated the same way.
ACTION_VERBS = words(
    "hunt kill slay attack fight shoot hit punch strike kick smash destroy defeat eliminate blow "
    "burn stab chase catch tame pet feed milk shear capture obtain get collect gather harvest "
    "acquire grab pick take bring fetch carry loot steal mine chop cut break find locate search "
    "seek look spot discover visit approach reach enter face watch observe stare track centre "
    "center focus touch push pull press flip toggle open close unlock lock use activate hold "
    "lift eat consume water clean wash retrieve deliver defend protect guard knock ring follow"
)
KNOWN_VERBS = (
    NON_OBJECT_VERBS | MOTION_VERBS | POSITION_VERBS | PLACING_VERBS | AIMING_VERBS | ACTION_VERBS
)
INTO = words("into inside through")
TOWARDS = words("to towards toward into onto through for at near beside by behind")
AT = words("at on onto near beside by behind under next close closer in")  # position verbs
PARTICLES = words("up down on off at for to towards toward into onto through over around out")
# Leading words of "close to", "next to", "right up to", "all the way to": the object follows.
APPROACH = words("close closer next near nearer right up over back all the way across along")
NEAR = words("near nearer beside behind in inside under underneath")  # "look inside the box"
NEGATORS = words(
    "dont doesnt didnt shouldnt wont cant cannot mustnt not never no avoid avoiding ignore "
    "ignoring without except instead rather nor forget"
)
OPENERS = words(
    "please now first then next finally quickly just carefully also you we i must should need "
    "needs have has to try tries lets let us can could will would is are be am always "
    "um uh erm hmm ok okay hey so well alright like basically actually youll youre theyll theres "
    "heres"
)
SUBORDINATORS = words("after before once when whenever while until till if unless as")
CLAUSE_SUBORDINATORS = words("when whenever while until till if unless")  # cut mid-clause too
CONJUNCTIONS = words("and then but or so plus nor")
VERB_OPENING = words("to by without")  # open a verb phrase: "to unlock", "by shooting"
BOUNDARY = frozenset(",;.!?:()")
DETERMINERS = words(
    "a an the some any this that these those my your his her its our their every each all both "
    "either few several many much more most other another lots lot of bunch pair couple me us "
    "him them it yourself myself one two three four five six seven eight nine ten twice"
)
PRONOUNS = words(
    "it them you me us him her he she they we i this that these those what which who whom where "
    "whatever whichever something anything everything nothing someone anyone everyone yourself "
    "myself itself themselves here there"
)
PREPOSITIONS = words(
    "in on at by near from into inside under over above below behind beside around through "
    "across along to for of with without using than like toward towards until onto off "
    "while before after as"
)
ADVERBS = words("instead again now first then too also here there once twice please")
PHRASE_ENDS = PREPOSITIONS | NEGATORS | ADVERBS | PRONOUNS | words("up down out away")
NON_IDENTIFYING = words(
    "big small large little tiny huge giant tall short long nearest closest nearby near far "
    "farthest furthest next first second third last other same new old shiny bright dark "
    "only single lone whole entire remaining hidden"
)
ADJECTIVE_ENDINGS = ("y", "ive", "ous", "ful", "less", "ed", "est", "ish", "ic", "able", "ible")
COLOURS = words(
    "red green blue yellow purple orange pink brown black white grey gray cyan magenta violet"
)
# Objects that are nothing but a shape: their colour identifies them (MiniWorld, BabyAI).
SHAPE_NOUNS = words(
    "ball box cube block sphere cylinder cone pyramid key object shape square circle triangle "
    "star disc disk token"
)
# Heads that are no visible object: interface, quantities, directions, the task itself, and
# the scene the agent is in (a room is where the objects are, not one of them).
ABSTRACT_NOUNS = words(
    "inventory menu score point health hp life live level stage game step time second minute "
    "turn way distance direction left right forward backward center centre middle nothing "
    "something anything everything task objective mission job aim it them yourself myself "
    "setting option screen camera view place spot area room maze world environment arena "
    "surroundings layout floor ground ceiling sky screenshot photo picture video note break "
    "kitchen hallway hall corridor basement attic road street highway freeway lane bathroom "
    "bedroom restroom washroom classroom storeroom corner edge side end top bottom position "
    "breath nap hello hi goodbye bye thanks"
)
AUX_NOUNS = words("can")  # the one auxiliary that is also a common object
PLURAL_HEADS = words("one ones")  # "the green one": a head from another clause
IE_NOUNS = words("zombie cookie movie pie tie hoodie rookie goalie brownie genie pixie")
MAX_PHRASE = 3
