# One MLflow run per dbql run (pip install 'dbql[mlflow]'; docs/tracking.md); a server:
# logger.tracking_uri=http://127.0.0.1:5000
mlflow: true
