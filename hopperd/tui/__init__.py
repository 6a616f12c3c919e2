"""The operator's console: a Textual app talking to the daemon over its control socket."""
