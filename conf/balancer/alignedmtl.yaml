# torchjd aggregator alignedmtl (gradient-space method).
name: alignedmtl
