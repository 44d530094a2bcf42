"""A second data source for Sentinel: a robot arm simulated in MuJoCo, written as voraus-AD
parquet (see README.md)."""
