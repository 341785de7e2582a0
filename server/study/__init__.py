"""The study: protocol, counterbalancing, questionnaires, the trial store."""
