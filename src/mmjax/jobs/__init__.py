"""The jobs, each a thin layer over the engine and the searches (`mmjax.search`): `simulate`, `montecarlo`,
`sweep`, `tune`, `worst`, `sensitivity`, `repair`."""
