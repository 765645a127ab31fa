"""The paper's control maths: kinematics, the feedback laws, offline simulation, scenarios and figures.

Pure numpy/scipy (matplotlib for figures): no Zenoh, no FastAPI, no I/O but files."""
