"""Write ``lipsync/data/espeak_ipa.tsv``: how the installed espeak-ng reads its own phoneme mnemonics in
IPA, per voice language: ``python3 -m lipsync.gen_espeak_ipa``.

espeak-ng mnemonics are per phoneme table (``r`` is [ɹ] in English, [ʁ] in French). The library writes
a mnemonic's IPA from an explicit IPA name when the table gives one, else from a character table
(Kirshenbaum ASCII -> IPA, :data:`lipsync.phonology.KIRSHENBAUM`). This tool asks espeak-ng itself:
for every voice and every mnemonic of its phoneme table (and the tables it inherits, read from
``phontab``), ``espeak_TextToPhonemes("[[m]]")`` in IPA mode. Only readings that differ from the
character table are written, so the file holds exactly the language-specific readings. A developer
tool (it needs espeak-ng); the service only reads the TSV.
"""

from __future__ import annotations

import ctypes
import subprocess
import sys
from pathlib import Path

from . import tts
from .phonology import kirshenbaum_ipa

_PHONEMES_IPA = 0x02


def _tables(data: Path) -> dict[str, tuple[list[str], int]]:
    """phontab: table name -> (its own mnemonics, 1-based index of the table it includes or 0)."""
    raw = (data / "phontab").read_bytes()
    out: dict[str, tuple[list[str], int]] = {}
    names: list[str] = []
    p = 4
    for _ in range(raw[0]):
        n, inc = raw[p], raw[p + 1]
        p += 4
        name = raw[p:p + 32].split(b"\0")[0].decode()
        p += 32
        mn = []
        for _k in range(n):
            m = int.from_bytes(raw[p:p + 4], "little")
            p += 16  # sizeof(PHONEME_TAB): mnemonic, flags (uint32), program (uint16), 6 bytes
            mn.append(m.to_bytes(4, "little").rstrip(b"\0").decode("latin-1"))
        names.append(name)
        out[name] = (mn, inc)
    return out


def _chain(tables: dict[str, tuple[list[str], int]], name: str) -> list[str]:
    order = list(tables)
    seen: list[str] = []
    while name and name not in seen:
        seen.append(name)
        inc = tables[name][1]
        name = order[inc - 1] if inc > 0 else ""
    mn: list[str] = []
    for t in seen:
        mn += [m for m in tables[t][0] if m and m not in mn]
    return mn


def _voices(data: Path) -> list[tuple[str, str, str]]:
    """(language code, phoneme table, voice name) per voice, from the voice files under ``lang/``."""
    out = []
    for f in sorted((data / "lang").rglob("*")):
        if not f.is_file():
            continue
        lang, table = "", ""
        for line in f.read_text(encoding="utf-8", errors="replace").splitlines():
            toks = line.split()
            if len(toks) >= 2 and toks[0] == "language" and not lang:
                lang = toks[1].lower()
            if len(toks) >= 2 and toks[0] == "phonemes":
                table = toks[1]
        if lang:
            out.append((lang, table or lang, f.name))
    return out


def main() -> int:
    lib, _rate = tts._espeak()
    lib.espeak_TextToPhonemes.restype = ctypes.c_char_p
    lib.espeak_TextToPhonemes.argtypes = [ctypes.POINTER(ctypes.c_void_p), ctypes.c_int, ctypes.c_int]
    lib.espeak_SetVoiceByName.argtypes = [ctypes.c_char_p]
    info = subprocess.run(["espeak-ng", "--version"], capture_output=True, text=True).stdout
    data = Path(info.split("Data at:")[1].strip())
    tables = _tables(data)

    def t2p(text: str, mode: int) -> str:
        buf = ctypes.create_string_buffer(text.encode() + b"\0")
        ptr = ctypes.c_void_p(ctypes.addressof(buf))
        parts = []
        while ptr.value:
            r = lib.espeak_TextToPhonemes(ctypes.byref(ptr), 1, mode)
            parts.append((r or b"").decode("utf-8", "replace"))
        return "".join(parts).strip()

    # espeak_TextToPhonemes reads [[mnemonics]] only while the phoneme-input option of the last
    # espeak_Synth is on (espeakPHONEMES, 0x100): one silent synthesis sets it.
    keep = tts._CALLBACK(lambda wav, n, ev: 0)
    lib.espeak_SetSynthCallback(keep)
    dummy = b"[[a]]\0"
    lib.espeak_Synth(dummy, len(dummy), 0, 1, 0, 1 | 0x100, None, None)
    lib.espeak_Synchronize()
    rows: list[tuple[str, str, str]] = []
    for lang, table, voice in _voices(data):
        if table not in tables and lang.split("-")[0] in tables:
            table = lang.split("-")[0]
        if table not in tables:
            continue
        if lib.espeak_SetVoiceByName(voice.encode()) != 0:
            continue
        for m in _chain(tables, table):
            if m.startswith("_") or not m.isprintable() or "]" in m or "[" in m:
                continue
            # tone languages add a tone and a syllable mark: "a" -> "a_|", "a55"
            echo = t2p(f"[[{m}]]", 0).lstrip("'`,%=").removesuffix("_|").rstrip("0123456789")
            if echo != m:  # not a phoneme of this table as written (espeak read it as something else)
                continue
            ipa = t2p(f"[[{m}]]", _PHONEMES_IPA).lstrip("ˈˌ").rstrip("0123456789")
            if "(" in ipa or not ipa or ipa == kirshenbaum_ipa(m):
                continue
            rows.append((lang, m, ipa))
    out = Path(__file__).parent / "data" / "espeak_ipa.tsv"
    version = info.split("Data")[0].strip()
    header = ("# espeak-ng's own IPA for its mnemonics where it differs from the Kirshenbaum character\n"
              f"# table; written by `python3 -m lipsync.gen_espeak_ipa` from {version}.\n"
              "language\tmnemonic\tipa\n")
    out.write_text(header + "".join(f"{a}\t{b}\t{c}\n" for a, b, c in sorted(set(rows))), encoding="utf-8")
    print(f"{out}: {len(set(rows))} readings for {len({r[0] for r in rows})} languages")
    return 0


if __name__ == "__main__":
    sys.exit(main())
