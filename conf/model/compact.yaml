# Small enough that a trial trains in minutes on 2 CPU cores.
name: compact
width: 0.25
fc_dim: 512
dropout: 0.0
mirror: true             # evaluate as the mean over each pair and its left-right mirror image (two
                         # passes of the network). Measured on the default run, seeds 0 / 1: D-10F
                         # ADD 5.32 / 5.36 mm (false: 5.42 / 5.43), S-10F 4.06 / 4.11 (4.16 / 4.19)
reverse: false           # also average each pair with its time reversal (crops swapped, outputs
                         # negated; with mirror four passes): cancels a drift that does not depend
                         # on the frames' order (docs/RESULTS.md, 2026-12-22)
