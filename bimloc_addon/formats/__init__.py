"""Readers and writers for the files BIMLoc exchanges; each names the file and line on bad input."""
