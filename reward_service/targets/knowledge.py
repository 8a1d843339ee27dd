"""Minecraft (1.11, MineDojo's version) knowledge behind the rule-based target resolver.

The focal reward needs the *visible thing* the agent must centre, which is often not the word in
the instruction: "obtain beef" means walking up to a cow, "obtain log" means facing a tree,
"obtain apple" means oak leaves. The tables below encode that world knowledge once, as data, so
the rules in :mod:`reward_service.targets.rules` stay generic (they never look at a specific
prompt). Tables are plain ``canonical: alias, alias`` text because that is far easier to review
and extend than nested Python literals.

Kinds of phrase (what the resolver may do with a match):

* ``entity``   the thing itself (a mob, block, plant, structure); it is its own target.
* ``item``     something dropped or mined; the target is its *source* ("ender pearl" → enderman).
* ``artifact`` a crafted, placeable block (chest, bed): a target when sought, not when obtained
  (obtaining one means crafting it).
* ``scenery``  biomes and landscape (plains, river, the end): a target only if nothing else is
  named, because "hunt a squid in ocean" is about the squid.
* ``nontarget`` tools, armour, food and crafted items whose names contain a target word
  ("iron sword", "golden apple", "cooked beef"); matching them stops the inner word matching.

Canonical names are lowercase, singular and spaced, as the benchmark and CLIP prompts expect.
An alias written ``=alias`` is returned as written: used where Minecraft has several equally
official names (lapis, witch hut) and the instruction's own word is the safest answer.
"""

from __future__ import annotations

from typing import Literal

Kind = Literal["entity", "item", "artifact", "scenery", "nontarget"]


def _words(text: str) -> frozenset[str]:
    """A set of whitespace-separated words (keeps the long word lists readable)."""
    return frozenset(text.split())


_ENTITIES = """
bat; blaze; cave spider; donkey; elder guardian; endermite; ghast; guardian; husk; illusioner
chicken: hen, chick, rooster, chicken jockey, poultry; cow: cattle, bull, calf, ox, cow herd
creeper: charged creeper; ender dragon: dragon, enderdragon; enderman: ender man
evoker: evocation illager, evoker illager; horse: pony, stallion, mare, foal; llama; mule
iron golem: golem, villager golem; magma cube: magma slime, lava slime; parrot
mooshroom: mushroom cow, mooshroom cow, red mooshroom, mushroom cattle
ocelot: =cat, jungle cat, =kitten; pig: hog, piglet, swine, boar, piggy
polar bear: bear, white bear; rabbit: bunny, hare, killer bunny; sheep: lamb, ewe, ram
shulker; silverfish; skeleton: skeleton archer; skeleton horse; slime: slime cube
snow golem: snowman, snow man; spider: spider jockey; squid: octopus; stray; vex; witch
villager: =npc, trader, villager trader, =blacksmith, =librarian
vindicator: vindication illager; wither: wither boss; wither skeleton; zombie; zombie horse
wolf: =dog, puppy, wild wolf; zombie villager: villager zombie
zombie pigman: pig zombie, pigman, zombified piglin, zombie pig man, zombie pig
tree: trunk, tree trunk; leaves: leaf, foliage, tree leaves
stone: rock, smooth stone, stone block; granite; diorite; andesite; bedrock
mossy cobblestone: moss stone, mossy cobble; dirt: soil, dirt block, coarse dirt
grass: tall grass, tallgrass, long grass, grass block, lawn
sand: sand block; red sand; sandstone; red sandstone; gravel: gravel block; clay: clay block
hardened clay: =terracotta; snow: snow block, snow layer; ice: ice block; packed ice
obsidian: obsidian block; netherrack: nether rack; soul sand; glowstone: glow stone
magma block; end stone: endstone; purpur block: purpur; prismarine; sponge: wet sponge
mycelium; podzol; coal ore; iron ore; gold ore; diamond ore; redstone ore
=lapis lazuli ore: =lapis ore; =emerald ore; =nether quartz ore: =quartz ore
cactus: cacti; pumpkin; melon: melon block, watermelon
wheat: wheat crop, wheat plant, wheat field, crop; carrot: carrot crop, carrot plant
potato: potato crop, potato plant; beetroot: beetroot crop, beetroot plant
sugar cane: sugarcane, cane; cocoa: cocoa pod, cocoa plant; vine: vines
lily pad: lilypad, water lily; nether wart: netherwart; chorus plant: chorus tree, chorus
chorus flower; red mushroom; brown mushroom; mushroom: toadstool
huge mushroom: giant mushroom, mushroom block, big mushroom; fern: large fern
dead bush: deadbush, dead shrub; hay bale: hay block, hay
flower: blossom; red flower; yellow flower; poppy; dandelion; rose bush: rosebush, rose
tulip; allium; azure bluet: bluet; blue orchid: orchid; oxeye daisy: daisy
sunflower: sun flower; lilac; peony; cobweb: spider web, cobwebs
water: water source, pond, still water, water block; lake: lake water; underground lake
lava: lava source, lava pool; lava lake; waterfall: water fall; lavafall: lava fall
cave: cavern, secret cave; =ravine; village: town, village house, villager house; house
desert temple: desert pyramid, sand temple; =pyramid; jungle temple: jungle pyramid; =temple
ocean monument: monument, sea monument, water temple, underwater temple, guardian temple
woodland mansion: mansion, forest mansion; nether fortress: fortress, nether castle
stronghold; end city; end ship; mineshaft: abandoned mineshaft, mine shaft
dungeon: monster room; igloo; nether portal: portal; end portal: end portal frame
monster spawner: spawner, mob spawner, zombie spawner, skeleton spawner, spider spawner
swamp hut: =witch hut, =witch house
# after 1.11: not in MineDojo's world, but instructions name them and CLIP knows them
turtle; dolphin; drowned; phantom; fox; panda; bee; pillager; ravager; piglin; hoglin; strider
axolotl; goat; frog; glow squid; allay; warden; camel; sniffer; armadillo; =wandering trader
=cod; =salmon; =pufferfish; =tropical fish; bamboo; kelp; seagrass: sea grass; coral
sweet berry bush: sweet berries, berry bush; bee nest: beehive; =amethyst; copper ore
=ancient debris; pillager outpost: outpost; ruined portal; shipwreck; ocean ruins; igloo
bastion remnant: bastion; ancient city; buried treasure; desert well; trail ruins
"""

_ITEMS = """
cow: beef, raw beef, steak, leather, milk, milk bucket, bucket of milk
sheep: mutton, raw mutton, wool, lamb chop
pig: porkchop, pork chop, raw porkchop, pork, bacon, ham
chicken: raw chicken, feather, egg, chicken egg
rabbit: raw rabbit, rabbit hide, rabbit foot, rabbits foot
skeleton: bone
creeper: gunpowder, sulphur, sulfur
spider: string, spider eye
zombie: rotten flesh
enderman: ender pearl, enderpearl, pearl
blaze: blaze rod, blaze powder
ghast: ghast tear
slime: slimeball, slime ball
magma cube: magma cream
guardian: prismarine shard, prismarine crystal
evoker: totem of undying, totem
squid: ink sac, ink
shulker: shulker shell
wither skeleton: wither skeleton skull
wither: nether star
ender dragon: dragon egg, dragon breath
tree: log, wood, wood log, timber, lumber, oak wood or birch wood
oak leaves: apple
leaves: sapling
stone: cobblestone, cobble
gravel: flint
clay: clay ball
snow: snowball, snow ball
glowstone: glowstone dust
sugar cane: reeds, reed, sugar
cobweb: web
beetroot: beetroot seeds, beetroot seed
melon: melon slice, melon seeds
pumpkin: pumpkin seeds
chorus plant: chorus fruit
cocoa: cocoa beans, cocoa bean
grass: seeds, wheat seeds
coal ore: coal
iron ore: iron
gold ore: gold
diamond ore: diamond
redstone ore: redstone, redstone dust
=lapis: =lapis lazuli
=emerald
=quartz: =nether quartz
"""

_ARTIFACTS = """
chest: treasure chest, loot chest; crafting table: workbench, work bench; furnace; bed; door
torch; bookshelf; jukebox; note block; enchanting table: enchantment table; brewing stand
anvil; beacon; cauldron
"""

_SCENERY = """
plains; forest: woods; birch forest; roofed forest: dark forest; flower forest; sunflower plains
desert; jungle: jungle edge; taiga: cold taiga, mega taiga; swampland: swamp; extreme hills
savanna; mesa: badlands; ice plains: tundra, snowy tundra; ice spikes; cliff; overworld
mushroom island: mushroom fields, mushroom island shore; river: frozen river, stream
ocean: sea, deep ocean, frozen ocean; beach: stone beach, cold beach
mountain: hill, extreme hill; nether: the nether, hell; the end
"""

# Materials and crafted nouns: "<material> <noun>" is equipment or a crafted block, never a target
# (and must not match "iron" → iron ore or "stone" → stone inside "stone pickaxe").
_MATERIALS = _words(
    "wooden wood stone cobblestone iron golden gold diamond leather chain chainmail redstone "
    "lapis emerald coal quartz glass sand sandstone netherite"
)
_CRAFTED_NOUNS = (
    "sword,pickaxe,pick,axe,shovel,spade,hoe,helmet,chestplate,chest plate,leggings,boots,armor,"
    "armour,tool,block,ingot,nugget,bars,door,trapdoor,pressure plate,slab,stairs,stair,button,"
    "fence,wall,brick,horse armor,apple,carrot,torch,lamp,wire,repeater,comparator,weapon,gear,"
    "equipment,set,pane,bottle,plate,tools"
)
_SPECIES = ("oak", "birch", "spruce", "jungle", "acacia", "dark oak")
_WOOD_CRAFTS = "plank,planks,boat,door,fence,fence gate,stairs,slab,button,pressure plate,trapdoor"
_NONTARGETS = """
cooked beef, cooked chicken, cooked porkchop, cooked pork chop, cooked mutton, cooked rabbit,
cooked fish, cooked salmon, cooked cod, baked potato, rabbit stew, mushroom stew, beetroot soup,
pumpkin pie, carrot on a stick, fishing rod, flint and steel, speckled melon, glistering melon,
glass bottle, glass pane, flower pot, sea lantern, end crystal, end rod, end brick, nether brick,
red nether brick, netherbrick, ender chest, ender eye, eye of ender, fire charge, slime block,
bone meal, bone block, fermented spider eye, carved pumpkin, jack o lantern, water bucket,
lava bucket, bucket of water, bucket of lava, spawn egg, monster egg, grass path, tripwire hook,
trapped chest, cactus green, snow golem head, creeper head, zombie head,
skeleton skull, skull, dragon head, wood tool, wood tools
"""

# Words that, right after a named thing, make it a modifier of something built or decorative
# ("cow farm", "creeper statue", "zombie proof house"): the named thing is then no target.
CONSTRUCT_NOUNS = _words(
    "farm statue sculpture replica model house home base pen barn cage coop trap grinder "
    "generator shelter stable proof themed shaped planting project feature painting drawing "
    "costume skin decoration museum zoo arena factory"
)


def _parse(text: str) -> list[tuple[str, list[str]]]:
    """Parse ``canonical: alias, alias`` rows; ``;`` separates rows sharing a line."""
    rows: list[tuple[str, list[str]]] = []
    for line in text.strip().splitlines():
        for row in line.split(";"):
            head, _, tail = row.partition(":")
            if head.strip():
                rows.append((head.strip(), [a.strip() for a in tail.split(",") if a.strip()]))
    return rows


def _phrases() -> list[tuple[str, str, Kind]]:
    """Every (alias, canonical, kind) the matcher knows, in increasing precedence order.

    Later rows win on identical aliases, so entity names override generated non-targets
    ("stone block" is stone, "iron block" stays a crafted block).
    """
    out: list[tuple[str, str, Kind]] = []
    for mat in sorted(_MATERIALS):
        out += [(f"{mat} {noun}", "", "nontarget") for noun in _CRAFTED_NOUNS.split(",")]
    for sp in _SPECIES:
        out += [(f"{sp} {noun}", "", "nontarget") for noun in _WOOD_CRAFTS.split(",")]
    for chunk in _NONTARGETS.split(","):
        if chunk.strip():
            out.append((" ".join(chunk.split()), "", "nontarget"))
    tables: list[tuple[str, Kind]] = [
        (_SCENERY, "scenery"),
        (_ARTIFACTS, "artifact"),
        (_ITEMS, "item"),
        (_ENTITIES, "entity"),
    ]
    for text, kind in tables:
        for head, aliases in _parse(text):
            literal_head = head.startswith("=")
            canonical = head.lstrip("=")
            for alias in [head, *aliases]:
                name = alias.lstrip("=")
                target = name if alias.startswith("=") or literal_head else canonical
                out.append((name, target, kind))
    for sp in _SPECIES:
        tree, leaves = f"{sp} tree", f"{sp} leaves"
        names = [tree, f"{sp} log", f"{sp} wood"] + ([sp] if sp != "jungle" else [])  # biome
        out += [(n, tree, "entity") for n in names]
        out += [(leaves, leaves, "entity"), (f"{sp} leaf", leaves, "entity")]
        out.append((f"{sp} sapling", "leaves", "item"))
    return out


PHRASES: list[tuple[str, str, Kind]] = _phrases()
