"""The control process: the 500 Hz loop, the recorder, the typed messages to and from the server."""
