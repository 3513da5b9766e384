# torchjd aggregator dualproj (gradient-space method).
name: dualproj
