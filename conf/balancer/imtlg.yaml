# torchjd aggregator imtlg (gradient-space method).
name: imtlg
