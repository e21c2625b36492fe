"""Issue 39's goals against the rates of ``rate.sh`` (``rate/rate.json``, and
``rate_off/rate.json`` for the pose step alone): per task set, clean and noisy, the mean
successes of the eight sweeps (goal >= 10/11 clean, >= 9/11 noisy), the original test's
(>= 10.5 clean), blind failures (none), the mean final error (<= 0.5 degrees), and the
successes' time with and without the finisher.

    python studies/own_moves/goals.py outputs/own_moves > studies/own_moves/results/goals.md
"""

import json
import sys
from pathlib import Path

from sepn_drake.experiments.sweep import time_text


def rows(path: Path) -> dict:
    if not path.is_file():
        return {}
    return {(r["tasks_file"], r["condition"]): r for r in json.loads(path.read_text())["rows"]}


def met(ok: bool) -> str:
    return "met" if ok else "**missed**"


def main() -> None:
    root = Path(sys.argv[1] if len(sys.argv) > 1 else "outputs/own_moves")
    on, off = rows(root / "rate" / "rate.json"), rows(root / "rate_off" / "rate.json")
    sets = list(dict.fromkeys(key[0] for key in on))
    print("| task set | clean: mean of 8 (goal >= 10) | noisy (goal >= 9) | original test, "
          "clean (goal >= 10.5) | blind failures, clean + noisy (goal 0) | mean final error, "
          "clean / noisy (goal <= 0.5 deg) | pose step alone, clean / noisy (2 sweeps) | "
          "time to success, median / worst (s): finisher / pose step alone, clean |")
    print("|---|---|---|---|---|---|---|---|")
    for name in sets:
        clean, noisy = on.get((name, "sim")), on.get((name, "noisy"))
        if clean is None or noisy is None:
            continue
        blind = clean["failures"]["blind"] + noisy["failures"]["blind"]
        base = [off.get((name, c)) for c in ("sim", "noisy")]
        base_text = " / ".join(f"{b['mean']:.2f}" if b else "-" for b in base)

        print(f"| {name} | {clean['mean']:.2f} ({clean['min']}-{clean['max']}): "
              f"{met(clean['mean'] >= 10)} | {noisy['mean']:.2f} ({noisy['min']}-"
              f"{noisy['max']}): {met(noisy['mean'] >= 9)} | {clean['original_mean']:.2f}: "
              f"{met(clean['original_mean'] >= 10.5)} | {blind}: {met(blind == 0)} | "
              f"{clean['mean_final_error_deg']:.2f} / {noisy['mean_final_error_deg']:.2f}: "
              f"{met(max(clean['mean_final_error_deg'], noisy['mean_final_error_deg']) <= 0.5)}"
              f" | {base_text} | {time_text(clean.get('time_to_success'))}; "
              f"{time_text((base[0] or {}).get('time_to_success'))} |")


if __name__ == "__main__":
    main()
