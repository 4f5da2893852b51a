"""The size table in the README's "Wire protocol" section is what the vectors measure."""

import collections
import json
import pathlib
import re

ROOT = pathlib.Path(__file__).resolve().parents[2]


def test_readme_size_table_matches_the_vectors():
    frames = json.loads((ROOT / "protocol" / "vectors" / "frames.json").read_text())["frames"]
    typical = collections.defaultdict(list)
    largest = {}
    for v in frames:
        n = len(bytes.fromhex(v["wire"]))
        if v["name"].startswith("typical/"):
            typical[v["message_id"]].append(n)
        elif v["name"].startswith("largest/"):
            largest[v["message_id"]] = n
    section = (ROOT / "README.md").read_text().split("## Wire protocol", 1)[1]
    rows = re.findall(r"^\| (\d+) \|.*\| ([\d–]+) \| (\d+) \|$", section, re.MULTILINE)
    assert len(rows) == len(largest) == 15
    for message_id, typical_text, max_text in rows:
        sizes = typical[int(message_id)]
        expected = str(min(sizes)) if min(sizes) == max(sizes) else f"{min(sizes)}–{max(sizes)}"
        assert typical_text == expected, f"message {message_id}: README says {typical_text}"
        assert int(max_text) == largest[int(message_id)], f"message {message_id}: max"
