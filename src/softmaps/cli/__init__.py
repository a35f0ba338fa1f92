"""The ``softmaps`` command line: a thin layer over the library, one module per subcommand."""
