"""Training: the data a run trains on (``data``), the objects its config builds (``build``),
the run itself (``run.train``), its MLflow record (``record``, ``mlflow_store``), its budget,
the motion pretraining of the trunk (``pretrain``), the lost-object detector (``lost``) and
the job side of an Optuna trial (``trial``). Modules are imported where used: importing the
package loads nothing heavy."""
