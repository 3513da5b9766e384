"""The torchjd aggregators used as they are, without a setting of their own: ``pcgrad``
(``PCGrad``), ``upgrad`` (``UPGrad``), ``imtlg`` (``IMTLG``), ``dualproj`` (``DualProj``),
``alignedmtl`` (``AlignedMTL``)."""

from __future__ import annotations

from torchjd import aggregation

from swifttrack.losses.balancers._base import register_torchjd

PCGradBalancer = register_torchjd("pcgrad", lambda n: aggregation.PCGrad())
UpgradBalancer = register_torchjd("upgrad", lambda n: aggregation.UPGrad())
ImtlgBalancer = register_torchjd("imtlg", lambda n: aggregation.IMTLG())
DualprojBalancer = register_torchjd("dualproj", lambda n: aggregation.DualProj())
AlignedmtlBalancer = register_torchjd("alignedmtl", lambda n: aggregation.AlignedMTL())
