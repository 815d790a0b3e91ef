"""The recording script: a deterministic pool of English sentences and a greedy selection that
maximizes the coverage of diphones and triphones (Bailly et al. 2009, section 3.2: "the phonetic
content of these sentences is optimized by a greedy algorithm that maximizes statistical coverage of
triphones in the target language").

The pool is generated from a small grammar over hand-written word lists (common English words chosen
to span the phone inventory), with a seeded random generator: the same seed gives the same pool.
Selection needs each candidate's phones; :func:`festival_phones` gets them from Festival's front end
(text analysis, lexicon, post-lexical rules, no waveform), the same front end that later times the
recorded sentences.
"""

from __future__ import annotations

import random
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

#: The sentence of the paper's Figure 7; always part of the script so the figure can be redrawn.
FIGURE7 = "The lack of employment ensures that the poor earn less than it costs to survive."

NOUNS = """
actor album anchor angel apple arch army arrow author baby badge bakery banjo barber basket bath
beach beard bell bench bicycle birch bishop blanket boat bonfire book bottle boy bracelet branch bread
bridge brother bucket budget bush butcher button cabin cage cake camel candle canyon captain carpet
castle cattle cellar chair chapel cheese cherry chicken child chimney choir church circus citizen
clerk cliff clock cloud coach coffee coin collar cook copper cottage cousin cowboy crew crown cushion
daughter deer desert diamond doctor dolphin donkey dragon drawer drum eagle engine envelope factory
farmer feather fence festival fisherman flower forest fountain fox garage garden giant giraffe glove
goat goose government guitar hammer harbour hedge helmet hero hill horse island jacket jaguar jewel
journey judge jungle kettle king kitchen knight ladder lamp lawyer leather lemon letter library lion
lizard machine magazine major market meadow merchant message miner mirror monkey moon mountain mouse
museum needle nephew newspaper niece nurse ocean officer orange orchestra owl oyster painter palace
parcel parrot peach pencil pepper piano pigeon pillow pilot pirate planet poet pony potato prince
puppy purple queen rabbit radio railway reindeer ribbon river robot rocket ruler sailor saucer
scholar scissors shadow sheep shepherd shoe singer sister soldier spider spoon squirrel stranger
student sugar sweater table teacher thief thunder tiger tomato tourist towel tower treasure truck
tulip turtle uncle umbrella valley vase village violin visitor voyage wagon waiter wallet whale
window wizard wolf woman worker yacht zebra
""".split()

ADJECTIVES = """
ancient angry anxious awkward beautiful bitter black bold brave bright broken brown busy calm careful
charming cheerful chilly clever clumsy cold cozy crooked curious damp dark dear delicate dusty eager
early elegant empty enormous famous fancy fierce foolish fragile fresh friendly frozen gentle giant
glossy golden graceful greedy green grumpy happy heavy hollow honest huge humble hungry icy jolly
joyful large lazy little lonely loud lovely lucky magic mighty modest muddy narrow nervous noisy
odd old orange pale patient playful polite poor proud purple quick quiet rapid rare rough round
royal rusty sandy shiny short shy silent silver simple sleepy slow small smooth soft sour spotted
steady sticky strange strong sturdy sunny swift tall tame thick thin tidy tiny tough useful vast
violet warm weary wet white wicked wide wild wise wooden young yellow
""".split()

#: (base, past) forms of transitive verbs.
VERBS = [
    tuple(p.split("/"))
    for p in """
admire/admired allow/allowed answer/answered borrow/borrowed build/built buy/bought carry/carried
catch/caught chase/chased choose/chose clean/cleaned climb/climbed collect/collected cover/covered
decorate/decorated deliver/delivered destroy/destroyed discover/discovered draw/drew drop/dropped
enjoy/enjoyed examine/examined fetch/fetched fill/filled find/found fix/fixed follow/followed
forget/forgot gather/gathered grab/grabbed greet/greeted guard/guarded hide/hid hold/held hug/hugged
improve/improved invite/invited join/joined judge/judged keep/kept kick/kicked knit/knitted
launch/launched lift/lifted love/loved measure/measured mend/mended move/moved notice/noticed
obey/obeyed open/opened order/ordered paint/painted pack/packed pull/pulled push/pushed
question/questioned raise/raised reach/reached repair/repaired rescue/rescued ride/rode rob/robbed
sell/sold send/sent share/shared shave/shaved show/showed sketch/sketched squeeze/squeezed
steal/stole study/studied surprise/surprised teach/taught thank/thanked throw/threw touch/touched
trust/trusted usher/ushered view/viewed visit/visited wash/washed watch/watched weigh/weighed
wrap/wrapped
""".split()
]

#: (base, past) forms of intransitive verbs.
INTRANSITIVE = [
    tuple(p.split("/"))
    for p in """
appear/appeared argue/argued arrive/arrived bark/barked blush/blushed bounce/bounced breathe/breathed
cough/coughed crawl/crawled cry/cried dance/danced dive/dove doze/dozed fall/fell float/floated
frown/frowned gallop/galloped giggle/giggled glow/glowed growl/growled hurry/hurried jump/jumped
kneel/knelt laugh/laughed listen/listened march/marched nod/nodded pause/paused play/played
rest/rested roar/roared run/ran shiver/shivered shout/shouted sing/sang sleep/slept smile/smiled
sneeze/sneezed swim/swam travel/travelled wait/waited wander/wandered whisper/whispered yawn/yawned
""".split()
]

ADVERBS = """
badly boldly bravely briefly calmly carefully cheerfully clearly eagerly easily fairly freely gently
gladly happily honestly jealously joyfully loudly merely nervously neatly often patiently politely
proudly quickly quietly rarely roughly sadly seldom slowly smoothly softly suddenly surely swiftly
thoroughly truly warmly wisely yesterday
""".split()

NAMES = """
Adam Alice Arthur Bella Charlie Chloe Daniel Edith Ethan Fiona George Grace Harry Hugh Isabel Jack
Joseph Julia Kevin Laura Lucy Martha Michael Nathan Oliver Paula Peter Rachel Ruth Samuel Sophie
Thomas Ursula Victor Walter Yvonne Zoe
""".split()

PREPOSITIONS = """
above across after against along among around behind below beneath beside between beyond by
inside near outside over past through toward under upon with within without
""".split()

TIMES = [
    "at dawn",
    "at noon",
    "at midnight",
    "in the morning",
    "in the evening",
    "on Monday",
    "on Thursday",
    "last June",
    "next August",
    "every autumn",
    "during the storm",
    "before breakfast",
    "after lunch",
    "all week",
    "this year",
    "in winter",
    "on their birthday",
    "at the weekend",
]

PRONOUNS = ["He", "She", "They", "We", "You", "I"]
POSSESSIVES = ["my", "your", "his", "her", "our", "their"]
REPORT_VERBS = ["said", "thought", "knew", "heard", "believed", "noticed", "explained", "argued"]
COLOURS_AND_NUMBERS = ["two", "three", "four", "five", "six", "seven", "eight", "nine", "ten", "twelve"]


def _templates(r: random.Random) -> str:
    """One sentence from one of the grammar's templates, chosen by ``r``."""
    n = lambda: r.choice(NOUNS)  # noqa: E731
    a = lambda: r.choice(ADJECTIVES)  # noqa: E731
    v = lambda: r.choice(VERBS)  # noqa: E731
    iv = lambda: r.choice(INTRANSITIVE)  # noqa: E731
    k = r.randrange(12)
    if k == 0:
        return f"The {a()} {n()} {v()[1]} the {n()} {r.choice(PREPOSITIONS)} the {n()}."
    if k == 1:
        return f"{r.choice(NAMES)} {v()[1]} a {a()} {n()} {r.choice(ADVERBS)}."
    if k == 2:
        return f"{r.choice(NAMES)} and {r.choice(NAMES)} {v()[1]} the {n()} {r.choice(TIMES)}."
    if k == 3:
        return f"Why did the {n()} {v()[0]} the {a()} {n()}?"
    if k == 4:
        return f"A {a()} {n()} {iv()[1]} {r.choice(PREPOSITIONS)} the {a()} {n()}."
    if k == 5:
        return f"{r.choice(PRONOUNS)} {r.choice(REPORT_VERBS)} that the {n()} was {a()}."
    if k == 6:
        return f"Please {v()[0]} the {a()} {n()} {r.choice(PREPOSITIONS)} {r.choice(POSSESSIVES)} {n()}."
    if k == 7:
        return f"The {n()} of the {a()} {n()} {iv()[1]} {r.choice(ADVERBS)}."
    if k == 8:
        return f"{r.choice(COLOURS_AND_NUMBERS).capitalize()} {a()} {n()}s {iv()[1]} {r.choice(TIMES)}."
    if k == 9:
        return f"Did {r.choice(NAMES)} {v()[0]} the {n()} or the {n()}?"
    if k == 10:
        return (
            f"When the {n()} {iv()[1]}, {r.choice(PRONOUNS)} "
            f"{v()[1]} {r.choice(POSSESSIVES)} {a()} {n()}."
        )
    return f"My {a()} {n()} will {v()[0]} your {n()} {r.choice(TIMES)}."


def candidate_pool(size: int = 6000, seed: int = 2009) -> list[str]:
    """``size`` distinct candidate sentences, deterministic for a given ``seed``; the paper's
    Figure-7 sentence comes first."""
    r = random.Random(seed)
    seen = {FIGURE7}
    out = [FIGURE7]
    while len(out) < size:
        s = _templates(r)
        if s not in seen:
            seen.add(s)
            out.append(s)
    return out


# --- coverage -----------------------------------------------------------------------------------------


def units(phones: Sequence[str], *, pause: str = "pau") -> tuple[set[tuple[str, ...]], set[tuple[str, ...]]]:
    """The diphones and triphones (sets of phone tuples) of one utterance's phone sequence (P,),
    pauses included so that utterance-initial and -final transitions count."""
    p = list(phones)
    di = {tuple(p[i : i + 2]) for i in range(len(p) - 1)}
    tri = {tuple(p[i : i + 3]) for i in range(len(p) - 2)}
    return di, tri


@dataclass
class Selection:
    """Indices into the pool (in selection order) and the coverage they reach."""

    indices: list[int]
    diphones: int
    triphones: int
    pool_diphones: int
    pool_triphones: int


def greedy_select(
    phone_lists: Sequence[Sequence[str]],
    n: int,
    *,
    triphone_weight: float = 0.5,
    forced: Iterable[int] = (0,),
    max_phones: int = 60,
) -> Selection:
    """Greedy set cover: repeatedly take the candidate whose not-yet-covered diphones (weight 1) and
    triphones (weight ``triphone_weight``) add the most per phone, until ``n`` are chosen. Candidates
    with more than ``max_phones`` phones are skipped; ``forced`` indices are taken first. Ties go to
    the lower index, so the selection is deterministic. Uses lazy evaluation: a candidate's gain can
    only shrink as coverage grows, so a stale upper bound is re-scored only when it reaches the top."""
    import heapq

    cand = [units(p) for p in phone_lists]
    length = [max(1, len(p)) for p in phone_lists]
    covered_di: set[tuple[str, ...]] = set()
    covered_tri: set[tuple[str, ...]] = set()
    chosen: list[int] = []

    def gain(i: int) -> float:
        di, tri = cand[i]
        return (len(di - covered_di) + triphone_weight * len(tri - covered_tri)) / length[i]

    def take(i: int) -> None:
        chosen.append(i)
        covered_di.update(cand[i][0])
        covered_tri.update(cand[i][1])

    for i in forced:
        if i < len(cand) and i not in chosen:
            take(i)
    heap = [(-gain(i), i) for i in range(len(cand)) if i not in chosen and len(phone_lists[i]) <= max_phones]
    heapq.heapify(heap)
    taken = set(chosen)
    while len(chosen) < n and heap:
        neg, i = heapq.heappop(heap)
        if i in taken:
            continue
        g = gain(i)
        if heap and g < -heap[0][0] - 1e-12:
            heapq.heappush(heap, (-g, i))
            continue
        take(i)
        taken.add(i)
    all_di: set[tuple[str, ...]] = set()
    all_tri: set[tuple[str, ...]] = set()
    for di, tri in cand:
        all_di |= di
        all_tri |= tri
    return Selection(chosen, len(covered_di), len(covered_tri), len(all_di), len(all_tri))


def coverage(phone_lists: Iterable[Sequence[str]]) -> dict[str, int]:
    """Counts over a set of utterances: phones, distinct phones, diphones and triphones."""
    ph: Counter[str] = Counter()
    di: set[tuple[str, ...]] = set()
    tri: set[tuple[str, ...]] = set()
    for p in phone_lists:
        ph.update(p)
        d, t = units(p)
        di |= d
        tri |= t
    return {
        "phones": sum(ph.values()),
        "distinct_phones": len(ph),
        "diphones": len(di),
        "triphones": len(tri),
    }


def festival_phones(
    texts: Sequence[str], workdir: str, *, voice: str = "kal_diphone", chunk: int = 1000
) -> list[list[str]]:
    """Internal phones of each text from Festival's front end (lexicon, letter-to-sound and
    post-lexical rules, pauses), without waveform synthesis: about 5 ms per sentence."""
    import os
    import subprocess
    from pathlib import Path

    from ..phones import normalize
    from ..tts import _scheme_string, merge_pauses, parse_festival_segs

    out: list[list[str]] = []
    wd = Path(workdir)
    wd.mkdir(parents=True, exist_ok=True)
    for c0 in range(0, len(texts), chunk):
        part = texts[c0 : c0 + chunk]
        lines = [f"(voice_{voice})"]
        for j, t in enumerate(part):
            lines.append(f"(set! u (Utterance Text {_scheme_string(t)}))")
            lines.append(
                "(Initialize u)(Text u)(Token_POS u)(Token u)(POS u)(Phrasify u)(Word u)"
                "(Pauses u)(Intonation u)(PostLex u)(Duration u)"
            )
            lines.append(f"(utt.save.segs u {_scheme_string(str((wd / f'c{c0 + j}.segs').resolve()))})")
        script = wd / f"pool{c0}.scm"
        script.write_text("\n".join(lines) + "\n")
        subprocess.run(
            ["festival", "--batch", str(script)], check=True, capture_output=True, timeout=60 + len(part)
        )
        for j in range(len(part)):
            f = wd / f"c{c0 + j}.segs"
            segs = parse_festival_segs(f.read_text(), str(f))
            from ..segments import Segment

            names = normalize([s.phone for s in segs], "festival")
            out.append([s.phone for s in merge_pauses([Segment(p, 0, 1) for p in names])])
            os.unlink(f)
        os.unlink(script)
    return out
