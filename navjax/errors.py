"""The one exception type that the command line turns into a one-line message and exit code 2."""


class NavjaxError(ValueError):
    """Bad input or misuse.  The message is one line and names the file, line or field at fault."""

    def __init__(self, message: str, *, path=None, line=None, field=None):
        where = []
        if path is not None:
            where.append(str(path) + (f":{line}" if line is not None else ""))
        elif line is not None:
            where.append(f"line {line}")
        if field is not None:
            where.append(f"field '{field}'")
        prefix = " ".join(where)
        text = f"{prefix}: {message}" if prefix else message
        super().__init__(" ".join(text.split()))  # always one line
        self.message, self.path, self.line, self.field = message, path, line, field
