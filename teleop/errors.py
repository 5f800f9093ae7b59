"""The errors every program reports as a user mistake: exit status 2 and one line, no traceback."""

from netem.profiles import ProfileError
from teleop.config.scenario import ScenarioError
from teleop.results.outputs import OutputError

USER_ERRORS = (ScenarioError, ProfileError, OutputError, ValueError)
