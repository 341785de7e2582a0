"""The local device client: reads a force joystick, talks to the server, renders force."""
