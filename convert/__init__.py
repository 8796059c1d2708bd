"""PyTorch checkpoint -> orbax tree converters. They need torch; the t2mjax library never imports this package."""
