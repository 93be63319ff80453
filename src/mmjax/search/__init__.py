"""Gradient searches through the differentiable rollout, between the engine and the jobs: gain tuning
(`tuning`), the worst-case ascent over the uncertainty box (`worst_case`) and the exact local
sensitivities (`local_gradients`). The jobs (`mmjax.jobs.tune`, `mmjax.jobs.worst`,
`mmjax.jobs.sensitivity`) read the spec, journal the phases and write the results files around them.
"""
