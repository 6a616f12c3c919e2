"""Modal dialogs: a yes/no confirmation (reset, parameter changes) and the recording note."""

from __future__ import annotations

from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, Vertical
from textual.screen import ModalScreen
from textual.widgets import Button, Input, Label

_DIALOG_CSS = """
{name} {{ align: center middle; background: $background 60%; }}
{name} > Vertical {{ width: 64; max-width: 95%; height: auto; border: heavy $warning; background: $surface;
                    padding: 0 1; }}
{name} Label {{ width: 100%; margin-bottom: 1; }}
{name} Horizontal {{ height: auto; align: center middle; }}
{name} Button {{ margin: 0 2; }}
"""


class ConfirmScreen(ModalScreen[bool]):
    """Asks a yes/no question; dismisses with True only on an explicit yes."""

    DEFAULT_CSS = _DIALOG_CSS.format(name="ConfirmScreen")
    BINDINGS = [Binding("y", "answer(True)", "Yes"), Binding("n", "answer(False)", "No")]

    def __init__(self, question: str, yes: str = "Yes") -> None:
        super().__init__()
        self.question, self.yes = question, yes

    def compose(self) -> ComposeResult:
        with Vertical():
            yield Label(self.question, id="question")
            with Horizontal():
                yield Button(f"y {self.yes}", id="yes", variant="warning", compact=True)
                yield Button("n Cancel", id="no", variant="primary", compact=True)

    def on_mount(self) -> None:
        self.query_one("#no", Button).focus()  # the harmless answer is the default

    def on_button_pressed(self, event: Button.Pressed) -> None:
        event.stop()
        self.dismiss(event.button.id == "yes")

    def action_answer(self, yes: bool) -> None:
        self.dismiss(yes)


class NoteScreen(ModalScreen[str | None]):
    """Asks for the note of a new recording; None when cancelled."""

    DEFAULT_CSS = _DIALOG_CSS.format(name="NoteScreen")

    def compose(self) -> ComposeResult:
        with Vertical():
            yield Label("Start recording. Note (Enter to start):")
            yield Input(placeholder="e.g. delta_w sweep, 3 J", id="note")
            with Horizontal():
                yield Button("Start recording", id="yes", variant="success", compact=True)
                yield Button("Cancel", id="no", variant="primary", compact=True)

    def on_input_submitted(self, event: Input.Submitted) -> None:
        event.stop()
        self.dismiss(event.value)

    def on_button_pressed(self, event: Button.Pressed) -> None:
        event.stop()
        self.dismiss(self.query_one("#note", Input).value if event.button.id == "yes" else None)
