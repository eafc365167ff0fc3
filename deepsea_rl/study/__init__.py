"""Studies: from a sweep of training runs to a claims table (``python -m deepsea_rl.study``).

1. ``python train.py -m +study=evaluate env=roe,ope,dte algo.nstep=1,2,3,4,5,6 seed=1,2,3``
   trains every job and, as each ends, evaluates it on the test set (:mod:`.callbacks`,
   ``conf/study/evaluate.yaml``); at the end of the sweep the aggregation runs;
2. ``python -m deepsea_rl.study aggregate multirun/<...> --out results/<name>`` (re)builds
   ``study.md`` / ``study.json`` / figures (:mod:`.aggregate`) with rliable statistics and the
   claims of ``conf/study/claims.yaml`` (:mod:`.claims`).

``python -m deepsea_rl.study evaluate DIR...`` evaluates finished jobs of a sweep that ran
without ``+study=evaluate``; ``python -m deepsea_rl.study status DIR...`` lists the jobs' states.
Needs the ``study`` extra (``pip install -e '.[study]'``: rliable).
"""

from deepsea_rl.study.jobs import Job, JobStatus, evaluate_job, find_jobs, job_status, load_job

__all__ = ["Job", "JobStatus", "evaluate_job", "find_jobs", "job_status", "load_job"]
