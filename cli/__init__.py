"""The `dyna` command line: thin wrappers that parse, validate, call one library function, report."""
