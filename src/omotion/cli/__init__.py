"""The omotion command line (click): a thin shell over the library."""
