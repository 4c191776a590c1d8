# Nothing but a comment: the document is empty.
