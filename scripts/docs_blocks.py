"""Write the generated blocks of the documents from a run's output, and keep that output in
docs/ so a test can check the documents against it.

    python scripts/docs_blocks.py --compare runs/compare/compare.json
        # docs/compare/compare.json (without the rerun commands) and the compare:* blocks of
        # README.md, docs/compare.md, docs/reproduction.md, docs/paper-notes.md
    python scripts/docs_blocks.py --card runs/card/scorecard.json
        # docs/evaluate/scorecard.json and the card block of docs/evaluate.md
    python scripts/docs_blocks.py --gym-card runs/gymcard/gym_card.json
        # docs/evaluate/gym_card.json and the Gymnasium card block of docs/evaluate.md
    python scripts/docs_blocks.py --hardware-card runs/hwcard/hardware_card.json
        # docs/evaluate/hardware_card.json and the hardware card block of docs/evaluate.md

Prints every document it changed.
"""

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ftsmc.reports import compare_docs, doc_blocks  # noqa: E402
from ftsmc.reports.scorecard import markdown  # noqa: E402
from ftsmc.reports.scorecard_backends import gym_markdown, hardware_markdown  # noqa: E402

CARD_DATA = "docs/evaluate/scorecard.json"
CARD_DOC = "docs/evaluate.md"
CARD_BLOCK = "evaluate:card"
BACKEND_CARDS = {"gym": ("docs/evaluate/gym_card.json", "evaluate:gym", gym_markdown),
                 "hardware": ("docs/evaluate/hardware_card.json", "evaluate:hardware",
                              hardware_markdown)}


def card_block(card: dict) -> str:
    """The card's own Markdown, its headings two levels down (it sits in a ## section)."""
    return doc_blocks.demoted(markdown(card), 2).rstrip("\n")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--compare", help="a compare.json of ftsmc compare")
    parser.add_argument("--card", help="a scorecard.json of ftsmc evaluate")
    parser.add_argument("--gym-card", help="a gym_card.json of ftsmc evaluate --backend gym")
    parser.add_argument("--hardware-card", help="a hardware_card.json of ftsmc evaluate "
                        "--backend hardware")
    args = parser.parse_args()
    changed = []
    if args.compare:
        data = compare_docs.slim(json.loads(Path(args.compare).read_text()))
        target = ROOT / compare_docs.DATA
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_text(json.dumps(data, indent=1) + "\n")
        changed += [compare_docs.DATA, *compare_docs.update(ROOT, data)]
    if args.card:
        card = json.loads(Path(args.card).read_text())
        target = ROOT / CARD_DATA
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_text(json.dumps(card, indent=1) + "\n")
        changed.append(CARD_DATA)
        if doc_blocks.replace_block(ROOT / CARD_DOC, CARD_BLOCK, card_block(card)):
            changed.append(CARD_DOC)
    for kind, given in (("gym", args.gym_card), ("hardware", args.hardware_card)):
        if given:
            data_path, name, render = BACKEND_CARDS[kind]
            card = json.loads(Path(given).read_text())
            (ROOT / data_path).parent.mkdir(parents=True, exist_ok=True)
            (ROOT / data_path).write_text(json.dumps(card, indent=1) + "\n")
            changed.append(data_path)
            block = doc_blocks.demoted(render(card), 2).rstrip("\n")
            if doc_blocks.replace_block(ROOT / CARD_DOC, name, block):
                changed.append(CARD_DOC)
    for path in dict.fromkeys(changed):
        print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
