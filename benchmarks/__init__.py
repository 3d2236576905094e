"""Benchmarks and studies of dcaljax (`python -m benchmarks.<name>`). They are programs, and the
project's numbers are float64 ones: importing the package turns JAX's x64 mode on
(`dcaljax.use_x64`; the library itself leaves JAX's configuration alone)."""
import dcaljax as _dj

_dj.use_x64()
