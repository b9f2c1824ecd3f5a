"""`uavmec paper`: the paper's figures (Figs. 4-7), their claims C1-C19 (MODEL.md §5) and a report."""
