# A tab used for indentation.
blocks:
	- id: a
