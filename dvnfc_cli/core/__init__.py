"""Pure math of the onboard stack: numpy, OpenCV and filterpy only; no file I/O, no clocks."""
