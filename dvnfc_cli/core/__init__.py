"""Pure math of the onboard stack: numpy, OpenCV, filterpy and numba kernels only; no file I/O, no clocks."""
