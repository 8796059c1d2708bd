"""PyTorch reference modules written from the specs: numerical oracles for the parity tests, test code only."""
