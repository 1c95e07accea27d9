"""Name normalisation: CamelCase words, lookup keys, RoboCSE suffixes, the AI2-THOR type list."""
from __future__ import annotations

import json
import zipfile
from pathlib import Path

import pytest

from kg.vocabulary import ROOM_TYPES, SUFFIX_KINDS, thor_types
from models.store.names import kind_of, name_key, split_suffix, split_words, thor_name


@pytest.mark.parametrize("name, words", [
    ("CreditCard", ["credit", "card"]),
    ("TVStand", ["tv", "stand"]),
    ("CD", ["cd"]),
    ("ToiletPaperHanger", ["toilet", "paper", "hanger"]),
    ("living_room", ["living", "room"]),
    ("credit card", ["credit", "card"]),
    ("Credit-Card", ["credit", "card"]),
    ("Apple", ["apple"]),
])
def test_split_words(name: str, words: list[str]) -> None:
    assert split_words(name) == words


def test_all_spellings_share_one_key() -> None:
    spellings = ["CreditCard", "credit card", "creditcard", "CREDITCARD", "Credit_Card", " credit  card "]
    keys = {name_key(n) for n in spellings}
    assert keys == {"creditcard"}
    assert name_key("Cup") != name_key("Cups")


def test_bad_name_type() -> None:
    with pytest.raises(TypeError):
        split_words(None)  # type: ignore[arg-type]
    with pytest.raises(TypeError):
        name_key(3)  # type: ignore[arg-type]


def test_robocse_suffixes() -> None:
    assert split_suffix("bed.l") == ("bed", "l")
    assert split_suffix("apple.o") == ("apple", "o")
    assert split_suffix("kitchen.r") == ("kitchen", "r")
    assert split_suffix("Apple") == ("Apple", None)
    assert split_suffix("x.z") == ("x.z", None)  # not a RoboCSE suffix
    # the quirky name of the released entity2id.txt (a lost newline) stays whole
    assert split_suffix("glassbottle.okettle.o") == ("glassbottle.okettle.o", None)
    assert set(SUFFIX_KINDS) == {"o", "l", "r", "a", "s", "m"}


def test_thor_mapping() -> None:
    assert thor_name("apple") == "Apple"
    assert thor_name("creditcard") == "CreditCard"
    assert thor_name("credit card") == "CreditCard"
    assert thor_name("tvstand") == "TVStand"
    assert thor_name("living_room") == "LivingRoom"
    assert thor_name("kitchen") == "Kitchen"
    assert thor_name("nightstand") is None  # RoboCSE has it, iTHOR has no such type
    assert kind_of("Kitchen") == "room" and kind_of("Apple") == "object"


def test_type_list_is_the_118_ithor_types(shared_data: Path) -> None:
    """The project copy equals the types of the 120 iTHOR scenes in the pinned procthor wheel."""
    wheel = shared_data / "wheels" / "procthor-0.0.1.dev2-py3-none-any.whl"
    with zipfile.ZipFile(wheel) as z:
        dump = json.loads(z.read("procthor/databases/ai2thor-object-metadata.json"))
    rooms = ("kitchens", "living_rooms", "bedrooms", "bathrooms")
    types = {o["objectType"] for key in rooms for scene in dump[key] for o in scene}
    assert len(types) == 118
    assert set(thor_types()) == types
    assert list(thor_types()) == sorted(thor_types())
    assert not set(ROOM_TYPES) & types


def test_query_types_resolve() -> None:
    """The paper's 111 query types (the project copy) map to THOR names, but for 3 types of an older AI2-THOR."""
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "kg" / "data" / "query_types.txt"
    queries = [q.strip() for q in path.read_text().splitlines() if q.strip()]
    assert len(queries) == 111
    unmapped = sorted(q for q in queries if thor_name(q) != q)
    assert unmapped == ["Cart", "Lamp", "PaperTowel"]
