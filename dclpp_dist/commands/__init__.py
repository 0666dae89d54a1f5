"""One module per `dclpp-dist` subcommand, each with `register(subparsers)`."""
