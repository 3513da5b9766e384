# Where the project writes. Every folder is git-ignored and settable by environment.
root: ${swifttrack_root:}
output_dir: ${oc.env:SWIFTTRACK_OUTPUTS,${paths.root}/outputs}
data_dir: ${oc.env:SWIFTTRACK_DATA,${paths.root}/data}
# What the project derives from the data and can rebuild (context crops, parsed annotations,
# file digests, compiled aoti packages, auto's choices): beside the data, so that a run into
# new outputs reuses them. `python -m swifttrack.training.caches` lists them with sizes.
cache_dir: ${paths.data_dir}/cache
aoti_dir: ${paths.cache_dir}/aoti   # compiled packages of the fast inference modes
