"""The tables and verdicts ``bench_inference.py`` prints from its rows: medians per
backbone and mode, ``auto``'s verdict against the best pair, the default configuration's
step against one pass. Figures only; no time is ever asserted."""

from __future__ import annotations

import math

from _inference_timing import HEADLINE

from swifttrack.config import group_options

BACKBONES = tuple(group_options("backbone"))


def print_tables(rows: list[dict]) -> None:
    """Table 4.12 layout: one column per backbone; rows mean (s), sd (s), fps."""
    models = [r for r in rows if r["kind"] == "model"]
    nets = [r for r in models if r["mode"] != "identity"]
    keys = sorted({(r["device"], r["input_size"], r["preset"], r["mode"]) for r in nets})
    for device, S, preset, mode in keys:
        cols = {
            r["backbone"]: r
            for r in models
            if (r["device"], r["input_size"], r["preset"], r["mode"]) == (device, S, preset, mode)
        }
        names = [b for b in BACKBONES if b in cols]
        print(f"\nTime inference, batch 1 ({device}, {S}x{S}, {preset}, {mode})")
        print("\t" + "\t".join(names))
        print("Average Inference (s)\t" + "\t".join(f"{cols[b]['mean_s']:.5f}" for b in names))
        print("Inference sd (s)\t" + "\t".join(f"{cols[b]['sd_s']:.5f}" for b in names))
        print("Average Inference (fps)\t" + "\t".join(f"{cols[b]['fps']:.0f}" for b in names))
    e2e = [r for r in models if not math.isnan(r["e2e_1obj_s"])]
    if e2e:
        print("\nFramework per frame, median (FlowNetS@64; Table 4.13 layout: SwiftTrack column)")
        for r in e2e:
            ok = "ok" if r["e2e_ratio"] <= 2 else "MISSED"
            print(
                f"  {r['preset']:7s} {r['mode']:8s} 1 obj {r['e2e_1obj_s'] * 1e3:.2f} ms "
                f"({1 / r['e2e_1obj_s']:.0f} fps), 8 obj {r['e2e_8obj_s'] * 1e3:.2f} ms: "
                f"x{r['e2e_ratio']:.2f} (target <= 2: {ok}); network batch 1 back to back "
                f"{r['median_s'] * 1e3:.2f} ms, in the loop {r['e2e_1obj_network_s'] * 1e3:.2f} ms"
            )
    targets = {"full": 2.5e-3, "compact": 1.0e-3}
    print("\nTargets, batch-1 FlowNetS@64 on CPU (best mode):")
    for preset, target in targets.items():
        cand = [
            r
            for r in nets
            if (r["device"], r["backbone"], r["input_size"], r["preset"])
            == ("cpu", *HEADLINE, preset)
        ]
        if cand:
            best = min(cand, key=lambda r: r["mean_s"])
            ok = "met" if best["mean_s"] <= target else "MISSED"
            print(
                f"  {preset:7s}: mean {best['mean_s'] * 1e3:.3f} ms, median "
                f"{best['median_s'] * 1e3:.3f} ms ({best['mode']}, outputs within "
                f"{best['rel_diff']:.1e} of fp32) vs <= {target * 1e3:.1f} ms: {ok}"
            )


#: What ``auto`` is held to: within this fraction of the best pair at batch 1 and at 8
#: objects, and no slower than eager at any batch size printed (batch 1, ``--batch``, frames).
AUTO_WITHIN = 0.10


def print_auto_verdict(rows: list[dict]) -> None:
    """auto against its target, per network: its batch-1 median and 8-object frame against
    the best pair's, and each printed batch size against eager's (medians)."""
    nets = [r for r in rows if r["kind"] == "model" and r["mode"] != "identity"]
    for r in [r for r in nets if r["mode"] == "auto"]:
        same = [o for o in nets if all(o[k] == r[k] for k in ("device", "backbone", "input_size",
                                                              "preset"))]  # fmt: skip
        eager = next((o for o in same if o["mode"] == "eager_fp32"), None)
        others = [o for o in same if o["mode"] not in ("auto", "default")]
        if not others or eager is None:
            continue
        checks = [("batch 1", "median_s", min), ("8 objects", "e2e_8obj_s", min)]
        parts = []
        for label, key, pick in checks:
            best = pick((o for o in others if math.isfinite(o[key])), key=lambda o: o[key],
                        default=None)  # fmt: skip
            if best is None or not math.isfinite(r[key]):
                continue
            ok = r[key] <= (1 + AUTO_WITHIN) * best[key]
            parts.append(f"{label} {r[key] * 1e3:.3f} ms vs best {best[key] * 1e3:.3f} ms "
                         f"({best['mode']}): {'met' if ok else 'MISSED'}")  # fmt: skip
        slower = [
            label
            for label, key, worse in (
                ("batch 1", "median_s", r["median_s"] > eager["median_s"]),
                (f"batch {r['batch']}", "batch_fps", r["batch_fps"] < eager["batch_fps"]),
                ("1 object", "e2e_1obj_s", r["e2e_1obj_s"] > eager["e2e_1obj_s"]),
                ("8 objects", "e2e_8obj_s", r["e2e_8obj_s"] > eager["e2e_8obj_s"]),
            )
            if worse
        ]
        never = "met" if not slower else f"MISSED at {', '.join(slower)}"
        print(f"  auto, {r['backbone']}@{r['input_size']} {r['preset']}: " + "; ".join(parts)
              + f"; never slower than eager: {never}")  # fmt: skip


#: The default configuration's tracking step against the single pass (issue 29's targets).
STEP_OVER_SINGLE = 1.3
EIGHT_OVER_ONE = 2.0


def print_default_step(rows: list[dict]) -> None:
    """The headline: the default configuration's tracking step (``default``: its mirror and
    inference keys; ``default_reverse``: with the time reversal too) end to end at 1 and 8
    objects, beside one pass of ``auto`` (no views) and the framework without a network
    (``identity``: the crops and decode), medians."""
    e2e = [r for r in rows if r["kind"] == "model" and math.isfinite(r.get("e2e_1obj_s", math.nan))]
    for r in [r for r in e2e if r["mode"] in ("default", "default_reverse")]:
        same = {
            o["mode"]: o for o in e2e if (o["device"], o["preset"]) == (r["device"], r["preset"])
        }
        single, crops = same.get("auto"), same.get("identity")
        mirror, reverse = bool(r["mirror"]), bool(r.get("reverse", False))
        passes = 2 ** (mirror + reverse)
        line = (f"  {r['preset']:7s} (model.mirror={str(mirror).lower()}, "
                f"model.reverse={str(reverse).lower()}: "
                f"{passes} pass{'es' if passes > 1 else ''}, "
                f"{r['pair']}): "
                f"step 1 obj {r['e2e_1obj_s'] * 1e3:.3f} ms, 8 obj {r['e2e_8obj_s'] * 1e3:.3f} ms "
                f"(x{r['e2e_ratio']:.2f}, target <= {EIGHT_OVER_ONE:g}: "
                f"{'met' if r['e2e_ratio'] <= EIGHT_OVER_ONE else 'MISSED'})")  # fmt: skip
        if single is not None:
            k = r["e2e_1obj_s"] / single["e2e_1obj_s"]
            line += f"; one pass + crops (auto) 1 obj {single['e2e_1obj_s'] * 1e3:.3f} ms: x{k:.2f}"
            if mirror and not reverse:  # the target: the mirrored step
                line += (f" (target <= {STEP_OVER_SINGLE:g}: "
                         f"{'met' if k <= STEP_OVER_SINGLE else 'MISSED'})")  # fmt: skip
        if crops is not None:
            line += f"; crops and decode alone {crops['e2e_1obj_s'] * 1e3:.3f} ms"
        print(line)
