"""socnav-assist server: the web app, the live sessions, the study, the analysis and the CLI."""
