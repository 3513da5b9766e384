# MLflow tracking store: a SQLite database under outputs/ unless MLFLOW_TRACKING_URI is set.
tracking_uri: ${oc.env:MLFLOW_TRACKING_URI,sqlite:///${paths.output_dir}/mlflow.db}
experiment: swifttrack
run_name: null
log_checkpoint: true
