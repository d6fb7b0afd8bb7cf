"""How millsim's numba kernels are compiled: `jit` (the decorators every kernel uses, numba's
options, the cache's safety for two processes, shared kernels), `tweaks` (the changes to numba's
own behaviour that speed up millsim's compiles, in force only while one runs), `warmup` (the
second process that compiles half the kernels on a cold cache, following `compile_plan.json`).

The lowest layer of the package above the error types: it imports nothing else of millsim.
"""
