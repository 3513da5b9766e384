# Where the project writes. Every folder is git-ignored and settable by environment.
root: ${swifttrack_root:}
output_dir: ${oc.env:SWIFTTRACK_OUTPUTS,${paths.root}/outputs}
data_dir: ${oc.env:SWIFTTRACK_DATA,${paths.root}/data}
cache_dir: ${paths.output_dir}/cache
aoti_dir: ${paths.cache_dir}/aoti   # compiled packages of the fast inference modes
