"""``alohakit experiment SPEC.toml``: a grid of training runs evaluated under the protocol,
resumable, aggregated into the paper's table layout (spec.py the TOML and its grid,
runner.py the cells, aggregate.py the table, JSON and sweep plots)."""
