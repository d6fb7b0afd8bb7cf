"""Running jobs for a user: the job file (`config`), checkpoints (`checkpoint`), frames and
plots (`render`), the command line (`cli`) and the compile plans' recording (`record_plan`)."""
