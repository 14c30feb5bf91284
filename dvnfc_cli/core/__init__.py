"""Pure math of the onboard stack: numpy, OpenCV and numba kernels only; no file I/O, no clocks."""
