"""One module per `s2l` subcommand. Each defines `register(subparsers)`, which adds its parser
and sets `func` to a callable taking the parsed args and returning an exit code. Heavy imports
(torch, gtsam, rclpy) stay inside the functions so that `s2l --help` is instant."""
